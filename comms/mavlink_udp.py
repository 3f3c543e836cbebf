"""UDP endpoint and .tlog writer for MAVLink links (docs/design.md section 4). No pymavlink here.

UdpEndpoint binds a plain socket without SO_REUSEADDR / SO_REUSEPORT, so a second
process cannot silently share (and steal packets from) a port: binding a port in
use raises PortInUseError naming it. mavutil's udpin is deliberately not used.

The kernel's drops are counted (``counters["kernel_drops"]``, Linux): every socket
has SO_RXQ_OVFL on, so each datagram received with recvmsg carries the socket's
cumulative drop count (datagrams the kernel discarded, e.g. with the receive buffer
full) once it is not 0; ``stats()`` also reads the counter itself (SO_MEMINFO), which
sees drops after the last datagram received too.

TlogWriter writes the format pymavlink's tools read (mavlogdump.py,
mavutil.mavlink_connection): for every packet, an 8-byte big-endian unsigned
timestamp in microseconds, then the packet bytes. Timestamps are passed in by the
caller (sim time + a fixed epoch), so logs are deterministic.
"""
from __future__ import annotations

import errno
import math
import os
import select
import socket
import struct
import sys
from collections import Counter
from collections.abc import Callable

_TS = struct.Struct(">Q")  # tlog record timestamp: uint64 big endian [us since 1970]
_MAX_DATAGRAM = 65535
# Linux socket options (asm-generic/socket.h; Python's socket module lacks them)
_LINUX = sys.platform.startswith("linux")
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)   # a uint32 drop count in ancillary data
SO_MEMINFO = 55                                   # uint32[SK_MEMINFO_VARS]
_SK_MEMINFO_DROPS = 8                             # its index of the socket's drop count
_U32 = struct.Struct("=I")
_ANCILLARY = socket.CMSG_SPACE(_U32.size) if _LINUX else 0


def resolved(address: tuple[str, int]) -> tuple[str, int]:
    """(IPv4 address, port) as recvfrom reports a datagram's source (host names resolved)."""
    return socket.gethostbyname(address[0]), int(address[1])


class PortInUseError(OSError):
    """A UDP port is already bound by another socket (we never share ports)."""


def _fresh(path: str) -> str:
    """``path``, or the first ``<stem>.<n><suffix>`` not taken if it is."""
    stem, suffix = os.path.splitext(path)
    n = 0
    while os.path.exists(path):
        n += 1
        path = f"{stem}.{n}{suffix}"
    return path


class TlogWriter:
    """Append-only .tlog file. ``write(t_us, packet)`` stores ``epoch_us + t_us``.

    Give sim time as ``t_us`` and the scenario's fixed epoch as ``epoch_us``
    (``mavlink.tlog_epoch_s * 1_000_000``), or ``epoch_us=0`` and full timestamps.

    Buffered; ``flush()`` pushes to the OS, ``close()`` flushes and closes, after
    which the data is in the kernel and survives SIGTERM / SIGKILL of the process.
    Write one MAVLink packet per record (a datagram holding several packets would
    be misread as packet + garbage timestamp by the tools). A file already there (a node
    started again in the same run directory) is kept: this one is ``<name>.1.tlog``,
    ``<name>.2.tlog``, ... (``path`` says which).
    """

    def __init__(self, path: str | os.PathLike[str], epoch_us: int = 0):
        self.path = _fresh(os.fspath(path))
        self.epoch_us = int(epoch_us)
        self.records = 0
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, t_us: int, packet: bytes) -> None:
        ts = self.epoch_us + int(t_us)
        if not 0 <= ts < 2**64:
            raise ValueError(f"tlog timestamp {ts} us out of uint64 range")
        self._f.write(_TS.pack(ts) + bytes(packet))  # one write per record
        self.records += 1

    def flush(self) -> None:
        self._f.flush()

    @property
    def closed(self) -> bool:
        return self._f.closed

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def source_address_for(host: str) -> str:
    """The local address this host's routing would send from to reach ``host`` (a UDP
    socket's connect sends nothing); "0.0.0.0" (any) when there is no route now, so a
    link bound to it can still reach the host once the route comes back."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host, 9))
        return probe.getsockname()[0]
    except OSError:
        return "0.0.0.0"
    finally:
        probe.close()


class UdpEndpoint:
    """One side of a UDP link on a plain socket.

    ``peer_host``/``peer_port`` given: datagrams go there. Not given: the peer is
    learned from the last datagram received, and sends before that are dropped
    (counted as ``no_peer``), which suits a ground-station port.

    ``tap`` (a TlogWriter) records every datagram sent and received, time-stamped
    by ``tap_clock()`` [us] (e.g. the current sim time); the tap is not closed here.
    ``counters``: sent, received, no_peer, refused, kernel_drops (Linux: datagrams for
    this socket the kernel discarded, as it last reported; ``stats()`` for the final).
    """

    def __init__(self, bind_host: str, bind_port: int, peer_host: str | None = None,
                 peer_port: int | None = None, *, tap: TlogWriter | None = None,
                 tap_clock: Callable[[], int] | None = None, max_batch: int = 1024):
        if tap is not None and tap_clock is None:
            raise ValueError("a tlog tap needs tap_clock (the timestamp source, us)")
        if (peer_host is None) != (peer_port is None):
            raise ValueError("give both peer_host and peer_port, or neither")
        self.counters: Counter[str] = Counter()
        self.tap = tap
        self.tap_clock = tap_clock
        self.max_batch = max_batch
        self.peer: tuple[str, int] | None = None if peer_host is None else (peer_host, int(peer_port))
        self._learn_peer = self.peer is None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((bind_host, bind_port))
        except OSError as exc:
            self._sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(
                    errno.EADDRINUSE,
                    f"UDP port {bind_port} on {bind_host} is already in use by another socket "
                    f"(ports are never shared: stop the other process or pick another port)") from exc
            raise
        if _LINUX:   # each datagram then says how many the kernel dropped before it
            self._sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        self.local_address: tuple[str, int] = self._sock.getsockname()
        self._poll = select.poll()
        self._poll.register(self._sock.fileno(), select.POLLIN)

    @property
    def port(self) -> int:
        return self.local_address[1]

    def set_peer(self, host: str, port: int) -> None:
        self.peer = (host, int(port))
        self._learn_peer = False

    def send(self, data: bytes) -> None:
        if self.peer is None:
            self.counters["no_peer"] += 1
            return
        if self.send_to(data, self.peer) and self.tap is not None:
            self.tap.write(self.tap_clock(), data)  # type: ignore[misc]

    def send_to(self, data: bytes, address: tuple[str, int]) -> bool:
        """One datagram to ``address`` (the peer's tap is ``send``'s); False if it did not
        go. A send never fails the caller: a link that is down (no route, network down,
        a full buffer) is counted by its errno name (``send_ENETUNREACH``, ...) and the
        next datagram tries again, as UDP is meant to be used."""
        try:
            self._sock.sendto(data, address)
        except ConnectionRefusedError:  # a late ICMP "port unreachable" from an earlier send
            self.counters["refused"] += 1
            return False
        except OSError as exc:          # ENETUNREACH, EHOSTUNREACH, ENETDOWN, ENOBUFS, ...
            self.counters["send_" + (errno.errorcode.get(exc.errno, "error"))] += 1
            return False
        self.counters["sent"] += 1
        return True

    def recv(self, timeout_s: float) -> list[bytes]:
        """Wait at most ``timeout_s`` for the first datagram, then take what is queued."""
        return [data for data, _ in self.recv_from(timeout_s)]

    def recv_from(self, timeout_s: float) -> list[tuple[bytes, tuple[str, int]]]:
        """``recv`` with each datagram's source address."""
        # poll first, and before each further read: an empty socket read raises
        # BlockingIOError, whose construction (strerror text) costs several times a
        # poll(0) syscall, and a lockstep tick reads its sockets a few times
        if not self._poll.poll(math.ceil(timeout_s * 1000.0) if timeout_s > 0 else 0):
            return []   # [s] -> [ms], rounded up
        return self._drain()

    def _drain(self) -> list[tuple[bytes, tuple[str, int]]]:
        out: list[tuple[bytes, tuple[str, int]]] = []
        sock, poll = self._sock, self._poll.poll
        while True:   # the caller's poll said readable
            try:
                if _LINUX:
                    data, ancillary, _, addr = sock.recvmsg(_MAX_DATAGRAM, _ANCILLARY,
                                                            socket.MSG_DONTWAIT)
                    if ancillary:   # only once the kernel has dropped one: rare
                        self._note_drops(ancillary)
                else:
                    data, addr = sock.recvfrom(_MAX_DATAGRAM, socket.MSG_DONTWAIT)
            except BlockingIOError:
                break
            except ConnectionRefusedError:   # an ICMP error, reported as readable
                self.counters["refused"] += 1
            else:
                out.append((data, addr))
                if self._learn_peer:
                    self.peer = addr
                if self.tap is not None:
                    self.tap.write(self.tap_clock(), data)  # type: ignore[misc]
            if len(out) >= self.max_batch or not poll(0):
                break
        self.counters["received"] += len(out)
        return out

    def _note_drops(self, ancillary) -> None:
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= _U32.size:
                self._kernel_drops(_U32.unpack_from(data)[0])

    def _kernel_drops(self, count: int) -> None:
        if count > self.counters["kernel_drops"]:   # cumulative: the largest is the newest
            self.counters["kernel_drops"] = count

    def stats(self) -> dict[str, int]:
        """``counters``, the kernel's drop count read from the socket itself (Linux, while
        open: a drop after the last datagram received reaches no ancillary data)."""
        if _LINUX and not self.closed:
            try:
                info = self._sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 64)
            except OSError:   # a kernel without SO_MEMINFO: the last ancillary count
                info = b""
            if len(info) >= 4 * (_SK_MEMINFO_DROPS + 1):
                self._kernel_drops(_U32.unpack_from(info, 4 * _SK_MEMINFO_DROPS)[0])
        return dict(self.counters)

    @property
    def closed(self) -> bool:
        return self._sock.fileno() == -1

    def close(self) -> None:
        if not self.closed:
            self._poll.unregister(self._sock.fileno())
            self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

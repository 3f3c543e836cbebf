"""Zenoh sessions of the gamma bus and what its links share (comms/zenoh_bus.py).

Every publisher is reliable, uses ``CongestionControl.BLOCK`` (the default DROP loses
messages at high rate) and one priority (``Priority.DATA``), so that Zenoh keeps
the order of everything one session sends (a vehicle's lockstep fence, put after
its subscription is declared, reaches the router after that declaration). Under the
low-latency transport (comms/zenoh_settings.py) congestion control is not applied: a
put writes to the link's socket on the caller's thread and would wait only on a full
send buffer, which ``TCP_SO_SNDBUF`` keeps from filling within a lease.

Here: the bus's errors, opening a session (``open_session``; a client's, retried),
publishers with that QoS, and ``_Link``, the receive queue and the close that every
link shares. A send after close raises ``BusClosedError``.
"""
from __future__ import annotations

import math
import os
import queue
import sys
import threading

# comms.zenoh_settings sets ZENOH_RUNTIME before zenoh is imported
from comms.zenoh_settings import _endpoints, zenoh_config

import zenoh  # after ZENOH_RUNTIME is set

_PRIORITY = zenoh.Priority.DATA
_CONGESTION = zenoh.CongestionControl.BLOCK
_RELIABILITY = zenoh.Reliability.RELIABLE


#: Zenoh's own log (Rust, to stdout), which only the router turns on
#: (``log_refused_sessions``): the target that accepts sessions, at DEBUG, writes a
#: line for every session its user/password authenticator refuses, with the reason
#: ("UsrPwd extension - Recv OpenSyn. Invalid user." or "... Invalid password."; Zenoh
#: 1.10 names neither the user nor the address on it), and one for every session
#: accepted ("New transport link accepted from <zid> ...: ... dst: tcp/<address>").
#: Nothing per message. ``RUST_LOG`` is ignored here: with it at DEBUG for every
#: target, Zenoh logs its whole configuration, the router's password included.
# a refused login (its reason), an accepted session (its address), and a refused second
# session of an identity already connected (the transport manager's TRACE): a few lines
# per connection attempt, none per message, no password
REFUSALS_LOG = ("zenoh_transport::unicast::establishment::accept=debug,"
                "zenoh_transport::unicast::manager=trace")


def log_refused_sessions() -> None:
    """Turn on ``REFUSALS_LOG`` in this process (once per process; later calls change
    nothing). Uncoloured unless stdout is a terminal."""
    if not sys.stdout.isatty():
        os.environ.setdefault("NO_COLOR", "1")    # read by Zenoh's log formatter
    rust_log = os.environ.pop("RUST_LOG", None)   # read by Zenoh's logger, at its start only
    try:
        zenoh.init_log_from_env_or(REFUSALS_LOG)
    finally:
        if rust_log is not None:
            os.environ["RUST_LOG"] = rust_log


class BusError(RuntimeError):
    """Base of the errors of the Zenoh bus (this module and comms/zenoh_bus.py)."""


class BusConnectError(BusError, ConnectionError):
    """A session could not be opened: no router answered in time, or a listen
    endpoint could not be bound (port in use, bad address)."""


class BusClosedError(BusError):
    """send/deliver on a link that was closed."""


def open_session(cfg: zenoh.Config, what: str = "zenoh session") -> zenoh.Session:
    """``zenoh.open(cfg)`` with a failure raised as ``BusConnectError`` naming ``what``.

    For tools and tests that need a raw session (e.g. to publish on a key no link
    uses); the caller closes it (``session.close()``).

    ``zenoh.open`` blocks in native code for up to its connect timeout, where Python
    runs no signal handler: it runs on a thread of its own while this one waits in short
    slices, so a stop request (runtime/process.py) is handled at once."""
    done: dict = {}

    def opener() -> None:
        try:
            done["session"] = zenoh.open(cfg)
        except BaseException as exc:   # noqa: BLE001 - handed to the waiting thread
            done["error"] = exc
    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.05)
    error = done.get("error")
    if isinstance(error, zenoh.ZError):
        raise BusConnectError(f"{what}: {error}") from error
    if error is not None:
        raise error
    return done["session"]


def _open_client(connect_endpoints, connect_timeout_s: float, who: str,
                 auth: dict | None = None) -> zenoh.Session:
    """A client session to the router, retried for ``connect_timeout_s``."""
    eps = _endpoints(connect_endpoints, "connect", for_connect=True)
    cfg = zenoh_config("client", connect=eps, connect_timeout_s=connect_timeout_s, auth=auth)
    hint = (" (or it refused this session: wrong credentials, or a session with this "
            "identity is already connected)") if auth else ""
    return open_session(cfg, f"{who}: no router reachable at {eps} within "
                             f"{connect_timeout_s:g} s{hint}")


def _check_timeout(timeout_s: float) -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
            or math.isnan(timeout_s) or timeout_s < 0:
        raise ValueError(f"timeout_s {timeout_s!r}: expected a number of seconds >= 0")
    return float(timeout_s)


_WAKE = object()  # put in a link's queue by close() to wake a blocked receive()


def _drain(q: queue.SimpleQueue, timeout_s: float, wait: bool) -> list:
    # ``empty()`` before each get: this thread is the only consumer, so a non-empty
    # queue gives an item without the cost of raising queue.Empty on every call
    out = []
    if wait and q.empty():
        if timeout_s <= 0:
            return out
        try:
            first = q.get(timeout=min(timeout_s, threading.TIMEOUT_MAX))
        except queue.Empty:
            return out
        if first is not _WAKE:
            out.append(first)
    while not q.empty():
        try:
            item = q.get_nowait()
        except queue.Empty:
            break
        if item is not _WAKE:
            out.append(item)
    return out


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    # express: sent at once, not held for batching: latency, not throughput, matters
    # (a lockstep tick waits for the gamma messages released to it).
    return session.declare_publisher(key, congestion_control=_CONGESTION, express=True,
                                     priority=_PRIORITY, reliability=_RELIABILITY)


def _matching(pub: zenoh.Publisher) -> bool:
    try:
        return bool(pub.matching_status.matching)
    except zenoh.ZError:  # session closed
        return False


class _Link:
    """Shared close/context-manager logic."""

    _session: zenoh.Session | None
    _entities: list
    _queue: queue.SimpleQueue

    def __init__(self) -> None:
        self._closed = False
        self._close_lock = threading.Lock()
        self._session = None
        self._entities = []
        self._queue = queue.SimpleQueue()
        self.send_failures = 0   # puts Zenoh refused on an open session (counted, not fatal)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent; never raises for
        an already closed session. Samples arriving meanwhile are ignored."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True  # callbacks check this first and return
            for entity in reversed(self._entities):
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            self._entities.clear()
            if self._session is not None:
                try:
                    self._session.close()
                except zenoh.ZError:
                    pass
            self._queue.put(_WAKE)  # a receive() blocked in another thread returns now

    def __enter__(self):
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _put(self, pub: zenoh.Publisher, payload: bytes, what: str) -> None:
        if not isinstance(payload, (bytes, bytearray)):
            raise TypeError(f"{what}: payload must be bytes, got {type(payload).__name__}")
        if self._closed:
            raise BusClosedError(f"{what}: link closed")
        try:
            pub.put(payload)
        except zenoh.ZError as exc:
            if self._closed:
                raise BusClosedError(f"{what}: link closed") from exc
            # a put Zenoh refuses while the session is open (its link gone, say) is
            # counted, never fatal: a link fails, the node does not; the next one tries again
            self.send_failures += 1

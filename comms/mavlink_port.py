"""One end of a vehicle's MAVLink link: codec + UDP endpoint + receiver (+ tlog).

The plant end and the autopilot end differ only in component id and in who logs:
the autopilot's endpoint taps every datagram it sends and receives into
``mavlink/vehicle-<id>.tlog``, so one file holds the whole link. ``now_us`` (sim
time) stamps the tlog; the owner sets it each tick. A ground station talks to the
vehicle's end, never to the companion's (sil/vehicle/links.py).
"""
from __future__ import annotations

from pathlib import Path

from comms.mavlink_codec import MavlinkCodec
from comms.mavlink_receiver import MavlinkReceiver
from comms.mavlink_udp import TlogWriter, UdpEndpoint, resolved
from comms.mavlink_vehicle import crc_extra_of
from runtime.signals import Measurement, Setpoint


class MavlinkPort:
    def __init__(self, system_id: int, component_id: int, bind: tuple[str, int],
                 peer: tuple[str, int], tlog_path: Path | None = None, tlog_epoch_us: int = 0,
                 wanted: frozenset[str] | None = None,
                 codec: MavlinkCodec | None = None, keep: frozenset[str] = frozenset(),
                 signer=None, verifier=None):
        self.system_id = system_id
        self.codec = codec or MavlinkCodec(system_id, component_id)
        self.receiver = MavlinkReceiver(expected_system=system_id, wanted=wanted, keep=keep)
        # MAVLink 2 signing (comms/mavlink_signing.py): sign what goes out, verify what
        # comes in before it is parsed; drops counted in ``signing_drops``
        self.signer, self.verifier = signer, verifier
        self.signing_drops: dict[str, int] = {}
        # without signing, only datagrams from the peer the link was set up with count
        self.fixed_peer = None if verifier is not None else resolved(peer)
        self.wrong_address = 0
        self.now_us = 0
        self.tlog = TlogWriter(tlog_path, tlog_epoch_us) if tlog_path is not None else None
        self.udp = UdpEndpoint(bind[0], bind[1], peer[0], peer[1], tap=self.tlog,
                               tap_clock=(lambda: self.now_us) if self.tlog else None)

    def send(self, packet: bytes) -> None:
        if self.signer is not None:
            packet = self.signer.sign(packet, crc_extra_of(packet))
        self.udp.send(packet)

    def report(self, packet: bytes) -> None:
        """Telemetry for the log only (not for the peer)."""
        if self.tlog is not None:
            self.tlog.write(self.now_us, packet)

    def signals(self, timeout_s: float) -> list[Measurement | Setpoint]:
        """Measurements / setpoints received within ``timeout_s`` (others counted)."""
        out = []
        verifier, peer = self.verifier, self.fixed_peer
        for datagram, address in self.udp.recv_from(timeout_s):
            if peer is not None and address != peer:
                self.wrong_address += 1
                continue
            if verifier is not None:
                reason = verifier.check(datagram)
                if reason is not None:
                    self.signing_drops[reason] = self.signing_drops.get(reason, 0) + 1
                    continue
            out += self.receiver.feed_signals(datagram)
        return out

    def counters(self) -> dict:
        return {"udp": self.udp.stats(), "mavlink": dict(self.receiver.counters),
                "ignored_types": dict(self.receiver.ignored_types),
                "signing_drops": dict(self.signing_drops), "wrong_address": self.wrong_address}

    def close(self) -> None:
        self.udp.close()
        if self.tlog is not None:
            self.tlog.close()

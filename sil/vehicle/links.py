"""The flight controller's two MAVLink links and their defences (docs/design.md section 4).

- ``companion``: the CPF autopilot. Accepted only as one MAVLink 2 frame per datagram
  from its system id (= vehicle id) and MAV_COMP_ID_ONBOARD_COMPUTER, and from the
  address the link was set up with (unless MAVLink 2 signing is on: then the
  signature is the identity). With ``bridge`` (a stock face: a Rover serves whatever
  comes on its port), frames of a ground station (a system id of ``gcs_systems``) that
  a bridge such as MAVProxy sends on this link are served too (its stream-rate
  requests, parameter reads, ...), but never its setpoints.
- ``gcs``: a ground station, reached at ``endpoints.gcs``; this end sends from its
  own socket and listens there for replies (as QGroundControl and MAVProxy expect).
  Only the ground stations' system ids (``gcs_systems``: the scenario's
  ``mavlink.gcs_system_ids``, 255 and 245 among them) from the configured GCS address
  (unless signed) are accepted here; setpoints never are. A frame of another id from
  that address is dropped (``wrong_system``) and its id kept in ``strangers`` (the
  vehicle says once, in a STATUSTEXT, that it does not serve it).

Every datagram dropped is counted per link and reason (``drops``), those the kernel
dropped before this process could read them included (``kernel_drops``,
comms/mavlink_udp.py); nothing from a dropped datagram reaches the vehicle. With
signing on, the signature is verified (HMAC first, then the replay rule:
comms/mavlink_signing.py) before anything in the frame is trusted.
"""
from __future__ import annotations

from collections import Counter

from comms.mavlink_codec import AUTOPILOT_COMPONENT
from comms.mavlink_receiver import MavlinkReceiver
from comms.mavlink_signing import Signer, Verifier
from comms.mavlink_udp import UdpEndpoint, resolved
from comms.mavlink_vehicle import VEHICLE_REQUESTS, VehicleCodec, crc_extra_of
from runtime.signals import Setpoint

GCS_SYSTEM = 255                 # MAVProxy's, QGroundControl's: served unless configured away
_SETPOINT_ID = 84   # SET_POSITION_TARGET_LOCAL_NED


class FcLink:
    def __init__(self, name: str, vehicle_id: int, endpoint: UdpEndpoint, codec: VehicleCodec,
                 fixed_peer: tuple[str, int] | None = None, signer: Signer | None = None,
                 verifier: Verifier | None = None, bridge: bool = False,
                 gcs_systems: frozenset[int] = frozenset({GCS_SYSTEM})):
        self.name, self.vid = name, vehicle_id
        self.gcs_systems = frozenset(gcs_systems)
        self.strangers: set[int] = set()   # system ids heard on the GCS link, not served
        self.told: set[int] = set()        # strangers told they are not served
        self.endpoint, self.codec = endpoint, codec
        self.fixed_peer = resolved(fixed_peer) if verifier is None and fixed_peer else None
        self.signer, self.verifier = signer, verifier
        companion = name == "companion"
        self.receiver = MavlinkReceiver(expected_system=vehicle_id if companion else self.gcs_systems,
                                        wanted=VEHICLE_REQUESTS,
                                        keep=VEHICLE_REQUESTS - {"SET_POSITION_TARGET_LOCAL_NED"})
        self.drops: Counter[str] = Counter()
        self.frames = 0
        self.companion_heartbeats = 0
        # a bridge's own frames (system 255) on the companion link, requests only
        self.bridged = MavlinkReceiver(expected_system=self.gcs_systems, wanted=VEHICLE_REQUESTS,
                                       keep=VEHICLE_REQUESTS - {"SET_POSITION_TARGET_LOCAL_NED"}) \
            if companion and bridge else None

    def send(self, packet: bytes) -> None:
        if self.signer is not None:
            packet = self.signer.sign(packet, crc_extra_of(packet))
        self.endpoint.send(packet)

    def receive(self, timeout_s: float) -> tuple[list[Setpoint], list]:
        """(setpoints, other messages) of what arrived within ``timeout_s``; the
        messages are pymavlink objects from an accepted source."""
        setpoints: list[Setpoint] = []
        rx = self.receiver
        for datagram, address in self.endpoint.recv_from(timeout_s):
            self.frames += 1
            reason = self._screen(datagram, address)
            if reason == "bridged":
                for sig in self.bridged.feed_signals(datagram):   # a setpoint: never obeyed
                    self.drops["setpoint_from_non_companion" if isinstance(sig, Setpoint)
                               else "not_a_request"] += 1
                continue
            if reason is not None:
                self.drops[reason] += 1
                continue
            before = rx.counters["heartbeat"], rx.counters["wrong_system"]
            for sig in rx.feed_signals(datagram):
                if isinstance(sig, Setpoint):
                    setpoints.append(sig)
                else:
                    self.drops["not_a_request"] += 1
            if rx.counters["wrong_system"] != before[1]:
                self.drops["wrong_system"] += 1
            if rx.counters["heartbeat"] != before[0] and self.name == "companion":
                self.companion_heartbeats += 1
        for sysid in sorted(self.strangers - self.told):   # at most 16, once each
            self.told.add(sysid)
            for packet in self.codec.statustext(
                    "warning", f"GCS system {sysid} not served (mavlink.gcs_system_ids)"):
                self.send(packet)
        messages, rx.inbox = rx.inbox, []
        if self.bridged is not None and self.bridged.inbox:
            messages += self.bridged.inbox
            self.bridged.inbox = []
        return setpoints, messages

    def _screen(self, d: bytes, address) -> str | None:
        """Why a datagram is dropped before parsing, or None."""
        if self.verifier is not None:
            reason = self.verifier.check(d)
            if reason is not None:
                return f"signing_{reason}"
        elif self.fixed_peer is not None and address != self.fixed_peer:
            return "wrong_address"
        one_v2 = len(d) >= 12 and d[0] == 0xFD and \
            len(d) == 12 + d[1] + (13 if d[2] & 1 else 0)
        if self.name == "companion":
            # our companion sends one MAVLink 2 frame per datagram: the header checked
            # here is then the only one (no second frame or MAVLink 1 frame slips past)
            if not one_v2:
                return "not_one_mavlink2_frame"
            if self.bridged is not None and d[5] in self.gcs_systems:
                return "bridged"
            if d[6] != AUTOPILOT_COMPONENT:
                return "wrong_component"
        elif one_v2 and (d[7] | d[8] << 8 | d[9] << 16) == _SETPOINT_ID:
            return "setpoint_from_non_companion"
        elif one_v2 and d[5] not in self.gcs_systems and len(self.strangers) < 16:
            self.strangers.add(d[5])   # still parsed: the receiver drops it (wrong_system)
        return None

    def counters(self) -> dict:
        """``drops`` by reason, the kernel's (``kernel_drops``: datagrams for this link's
        socket it discarded, never read) among them."""
        rx, udp = self.receiver, self.endpoint.stats()
        drops = dict(self.drops)
        if udp.get("kernel_drops"):
            drops["kernel_drops"] = udp["kernel_drops"]
        return {"frames": self.frames, "drops": drops, "mavlink": dict(rx.counters), "udp": udp}

    def close(self) -> None:
        self.endpoint.close()

"""MAVLink 2 datagrams -> signals for the autopilot <-> plant link (docs/design.md section 4).

MavlinkReceiver parses datagrams without ever raising and counts what it drops. The
messages the link uses become signals (SI, NED: runtime/signals.py): ODOMETRY
(LOCAL_NED / BODY_FRD) a Measurement, SET_POSITION_TARGET_LOCAL_NED (body-frame
velocity + yaw rate, MAV_FRAME_BODY_NED (8) or BODY_OFFSET_NED (9), see
comms/mavlink_codec.py) a Setpoint. The three messages read every tick or second
(ODOMETRY, SET_POSITION_TARGET_LOCAL_NED, HEARTBEAT) are unframed by
comms/mavlink_wire.py when intact; everything unusual goes through pymavlink's parser.
"""
from __future__ import annotations

import math
from collections import Counter
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_codec import PLANT_COMPONENT, _heading_from_q
from comms.mavlink_layouts import (_FAST, _HEARTBEAT, _ODOM_CHILD, _ODOM_FRAME, _ODOM_Q,
                                   _ODOM_TIME, _ODOM_VX, _ODOM_X, _ODOM_Y, _ODOM_YAWSPEED,
                                   _ODOMETRY)
from comms.mavlink_wire import Layout, frame_msg_id
from runtime.signals import Measurement, Setpoint

# setpoints accepted: body-frame velocities (frames 8 and 9), vx and yaw_rate used,
# x, y and z ignored
_BODY_VELOCITY_FRAMES = (_mav.MAV_FRAME_BODY_NED, _mav.MAV_FRAME_BODY_OFFSET_NED)
_MASK_MUST_USE = _mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | _mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
_MASK_MUST_IGNORE = (_mav.POSITION_TARGET_TYPEMASK_X_IGNORE | _mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
                     | _mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)


def setpoint_from_msg(msg: Any) -> Setpoint:
    """SET_POSITION_TARGET_LOCAL_NED -> Setpoint; ValueError if it is not a body-frame
    velocity + yaw-rate command this vehicle can follow (vy is ignored: no sway actuation)."""
    if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
        raise ValueError(f"not a setpoint: {msg.get_type()}")
    return _setpoint(msg.time_boot_ms, msg.vx, msg.yaw_rate, msg.type_mask, msg.coordinate_frame)


def _setpoint(time_boot_ms: int, vx: float, yaw_rate: float, mask: int, frame: int) -> Setpoint:
    if frame not in _BODY_VELOCITY_FRAMES:
        raise ValueError(f"unsupported coordinate_frame {frame}")
    if mask & _MASK_MUST_USE or (mask & _MASK_MUST_IGNORE) != _MASK_MUST_IGNORE \
            or mask & _mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
        raise ValueError(f"unsupported type_mask {mask}")
    if not (math.isfinite(vx) and math.isfinite(yaw_rate)):
        raise ValueError("non-finite setpoint")
    return Setpoint(time_boot_ms * 1000, vx, yaw_rate)  # [ms] -> [us]


def measurement_from_msg(msg: Any) -> Measurement:
    """ODOMETRY (LOCAL_NED / BODY_FRD) -> Measurement; ValueError otherwise. Its content
    (finite, within the envelope, plausible in time and place) is for the autopilot's
    intake to judge and count (autopilot/step.py), in every mode alike."""
    if msg.get_type() != "ODOMETRY":
        raise ValueError(f"not a measurement: {msg.get_type()}")
    return _measurement(msg.time_usec, msg.x, msg.y, msg.q, msg.vx, msg.yawspeed,
                        msg.frame_id, msg.child_frame_id)


def _measurement(time_usec: int, x: float, y: float, q: Any, vx: float, yawspeed: float,
                 frame_id: int, child_frame_id: int) -> Measurement:
    if frame_id != _mav.MAV_FRAME_LOCAL_NED or child_frame_id != _mav.MAV_FRAME_BODY_FRD:
        raise ValueError(f"unsupported frames {frame_id}/{child_frame_id}")
    return Measurement(time_usec, x, y, _heading_from_q(q), vx, yawspeed)


class Heartbeat(NamedTuple):
    """The last HEARTBEAT a receiver took (from its expected system)."""

    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    system_id: int
    component_id: int



class MavlinkReceiver:
    """Datagram parser that never raises. ``counters`` (a Counter) holds: datagrams,
    messages, bad_data (junk, bad CRC, truncated), wrong_system, and from
    ``to_signal``: measurement, setpoint, heartbeat, ignored (other types, also
    broken down in ``ignored_types``), unsupported (wrong frame/mask, a non-finite setpoint),
    wrong_target (a setpoint addressed to another system or component).

    With ``expected_system`` set, packets from any other system id (another vehicle,
    a ground station at 255) are dropped as wrong_system; a set of ids (ground stations
    of several ids) accepts any of them.
    """

    def __init__(self, expected_system: int | frozenset[int] | None = None,
                 wanted: frozenset[str] | None = None,
                 fast: bool = True, keep: frozenset[str] = frozenset()):
        # one id (the fast path compares it), or a set (``expected_systems``)
        self.expected_systems = frozenset(expected_system) \
            if isinstance(expected_system, (set, frozenset)) else None
        self.expected_system = None if self.expected_systems is not None else expected_system
        # other message types handed to the owner as pymavlink messages, in ``inbox``
        self.keep = keep
        self.inbox: list[Any] = []
        if wanted is not None:
            wanted = wanted | keep
        # Message types worth a full parse; a whole MAVLink 2 datagram of another type
        # is counted as ignored from its header alone (pymavlink's pure-Python parse
        # and CRC cost ~10 us a packet: most of a lockstep tick's MAVLink budget).
        self._skip_ids = None if wanted is None else frozenset(
            mid for mid, cls in _mav.mavlink_map.items() if cls.msgname not in wanted)
        self.counters: Counter[str] = Counter()
        self.ignored_types: Counter[str] = Counter()
        self.last_heartbeat: Heartbeat | None = None
        # fast=False sends every datagram through pymavlink: the reference the fast
        # path is tested against
        self._fast = {layout.msg_id: layout for name, layout in _FAST.items()
                      if fast and (wanted is None or name in wanted)}
        self._new_parser()

    def _new_parser(self) -> None:
        self._parser = _mav.MAVLink(None)
        self._parser.robust_parsing = True  # bad bytes -> BAD_DATA messages, not exceptions

    def feed(self, datagram: bytes) -> list[Any]:
        """Valid messages of one datagram (from the expected system, if set)."""
        self.counters["datagrams"] += 1
        out: list[Any] = []
        skip = self._skip_ids
        if skip is not None and len(datagram) >= 12 and datagram[0] == 0xFD:
            # MAVLink 2 header: len, incompat, compat, seq, sysid, compid, msgid (24 bit LE)
            if (len(datagram) == 12 + datagram[1] + (13 if datagram[2] & 1 else 0)
                    and (datagram[7] | datagram[8] << 8 | datagram[9] << 16) in skip):
                self.counters["ignored"] += 1
                return out
        try:
            msg = self._parser.parse_char(datagram)
            while msg is not None:
                if msg.get_type() == "BAD_DATA":
                    self.counters["bad_data"] += 1
                elif (self.expected_system is not None and msg.get_srcSystem() != self.expected_system) \
                        or (self.expected_systems is not None
                            and msg.get_srcSystem() not in self.expected_systems):
                    self.counters["wrong_system"] += 1
                else:
                    self.counters["messages"] += 1
                    out.append(msg)
                msg = self._parser.parse_char(b"")
            leftover = self._parser.buf_len() > 0  # a packet cut short: UDP will not finish it
        except Exception:  # noqa: BLE001 - never raise on wire data
            leftover = True
        if leftover:
            self.counters["bad_data"] += 1
            self._new_parser()
        return out

    def to_signal(self, msg: Any) -> Measurement | Setpoint | None:
        """Measurement / Setpoint for the messages the link uses, None (counted) otherwise."""
        kind = msg.get_type()
        try:
            if kind == "ODOMETRY":
                sig: Measurement | Setpoint = measurement_from_msg(msg)
                self.counters["measurement"] += 1
                return sig
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                if (msg.target_system not in (0, self.expected_system or msg.target_system)
                        or msg.target_component not in (0, PLANT_COMPONENT)):
                    self.counters["wrong_target"] += 1
                    return None
                sig = setpoint_from_msg(msg)
                self.counters["setpoint"] += 1
                return sig
        except ValueError:
            self.counters["unsupported"] += 1
            return None
        if kind == "HEARTBEAT":
            self.counters["heartbeat"] += 1
            self.last_heartbeat = Heartbeat(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode,
                                            msg.system_status, msg.get_srcSystem(),
                                            msg.get_srcComponent())
            return None
        if kind in self.keep:
            self.counters["kept"] += 1
            self.inbox.append(msg)
            return None
        self.counters["ignored"] += 1
        self.ignored_types[kind] += 1
        return None

    def feed_signals(self, datagram: bytes) -> list[Measurement | Setpoint]:
        layout = self._fast.get(frame_msg_id(datagram))
        if layout is not None:
            fields = layout.unframe(datagram)
            if fields is not None:
                return self._fast_signal(datagram, layout, fields)
        out = []
        for msg in self.feed(datagram):
            sig = self.to_signal(msg)
            if sig is not None:
                out.append(sig)
        return out

    def _fast_signal(self, datagram: bytes, layout: Layout, f: tuple) -> list:
        """``feed_signals`` of one intact frame of the per-tick pair, unpacked without
        pymavlink: the same signal, counters and rules as the general path."""
        c = self.counters
        c["datagrams"] += 1
        if (self.expected_system is not None and datagram[5] != self.expected_system) or \
                (self.expected_systems is not None and datagram[5] not in self.expected_systems):
            c["wrong_system"] += 1   # datagram[5]: the sysid
            return []
        c["messages"] += 1
        try:
            if layout is _HEARTBEAT:  # custom_mode, type, autopilot, base_mode, status, version
                c["heartbeat"] += 1
                self.last_heartbeat = Heartbeat(f[1], f[2], f[3], f[0], f[4], datagram[5], datagram[6])
                return []
            if layout is _ODOMETRY:
                sig: Measurement | Setpoint = _measurement(
                    f[_ODOM_TIME], f[_ODOM_X], f[_ODOM_Y], f[_ODOM_Q], f[_ODOM_VX],
                    f[_ODOM_YAWSPEED], f[_ODOM_FRAME], f[_ODOM_CHILD])
                c["measurement"] += 1
                return [sig]
            if f[13] not in (0, self.expected_system or f[13]) or f[14] not in (0, PLANT_COMPONENT):
                c["wrong_target"] += 1   # target_system, target_component
                return []
            sig = _setpoint(f[0], f[4], f[11], f[12], f[15])  # time, vx, yaw_rate, mask, frame
            c["setpoint"] += 1
            return [sig]
        except ValueError:
            c["unsupported"] += 1
            return []

"""MAVLink 2 codec (common dialect) for the autopilot <-> plant link (docs/design.md section 4).

This module (the way out: encoder, constants, quantization, flat-earth mapping) and
comms/mavlink_receiver.py (the way in) are the place where MAVLink's integer and
degree units appear; the message layouts are in comms/mavlink_layouts.py. Outside
them everything is SI and NED (runtime/signals.py).

- Setpoint -> SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED (8), type_mask 1511.
  ArduPilot (Rover/Copter "commands in guided mode" pages) documents frame 8 as
  "velocity directions are relative to the current vehicle heading" (positions as
  LOCAL_NED); BODY_OFFSET_NED (9) means the same for velocities and is accepted too.
- Measurement -> ODOMETRY, frame LOCAL_NED, child frame BODY_FRD, sway = NaN.
- Telemetry for a ground station: HEARTBEAT, GLOBAL_POSITION_INT, ATTITUDE,
  NAMED_VALUE_FLOAT.
- MavlinkReceiver (comms/mavlink_receiver.py) parses datagrams without ever raising
  and counts what it drops.
- Speed: pymavlink supplies the message definitions (ids, CRC_EXTRA, layouts) and
  parses everything unusual; the messages this link sends are framed, and the three
  it reads every tick or second (ODOMETRY, SET_POSITION_TARGET_LOCAL_NED, HEARTBEAT)
  unframed, by comms/mavlink_wire.py, byte-for-byte what pymavlink does (tested),
  at a fraction of its cost.
- quantize_measurement / quantize_setpoint: the real encode -> decode, so an
  in-process run sees exactly the numbers a multi-process run receives.

Nothing global is touched: pymavlink.dialects.v20.common is imported directly
(no mavutil, no MAVLINK20 / MAVLINK_DIALECT environment variables).
"""
from __future__ import annotations

import math
import struct
from typing import Any

from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_layouts import (_ATTITUDE, _GLOBAL_POSITION, _HEARTBEAT, _NAMED_FLOAT,
                                   _ODOMETRY, _SETPOINT)
from comms.mavlink_wire import Layout
from runtime.signals import Measurement, Setpoint

PLANT_COMPONENT = _mav.MAV_COMP_ID_AUTOPILOT1            # 1
AUTOPILOT_COMPONENT = _mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_TYPE_SUBMARINE = _mav.MAV_TYPE_SUBMARINE             # 12
MAV_TYPE_SURFACE_BOAT = _mav.MAV_TYPE_SURFACE_BOAT       # 11
MAV_TYPES = {"submarine": MAV_TYPE_SUBMARINE, "surface_boat": MAV_TYPE_SURFACE_BOAT}

SETPOINT_FRAME = _mav.MAV_FRAME_BODY_NED                 # 8, see module docstring
# x, y, z, vz, accelerations and yaw ignored; vx, vy and yaw_rate used (= 1511).
SETPOINT_TYPE_MASK = (
    _mav.POSITION_TARGET_TYPEMASK_X_IGNORE | _mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | _mav.POSITION_TARGET_TYPEMASK_Z_IGNORE | _mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | _mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | _mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | _mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE | _mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
assert SETPOINT_TYPE_MASK == 1511

EARTH_RADIUS_M = 6378137.0  # WGS84 equatorial radius, flat-earth mapping
_NAN = float("nan")
_COV_UNKNOWN = [_NAN] + [0.0] * 20  # ODOMETRY covariance: NaN first element = unknown
_UINT32_MAX = 2**32 - 1
_HDG_UNKNOWN = 65535  # GLOBAL_POSITION_INT.hdg: UINT16_MAX = unknown


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    r = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if r <= -math.pi else r


def _heading_from_q(q: Any) -> float:
    """Yaw (ZYX Euler) of a quaternion [w, x, y, z], wrapped to (-pi, pi]."""
    w, x, y, z = q
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return math.pi if yaw <= -math.pi else yaw


def _ms_from_us(t_us: int) -> int:
    """Sim time [us] -> MAVLink time_boot_ms (uint32 [ms]); sub-ms part dropped."""
    ms = int(t_us) // 1000
    if not 0 <= ms <= _UINT32_MAX:
        raise ValueError(f"time {t_us} us does not fit MAVLink's uint32 time_boot_ms")
    return ms


_MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version, as pymavlink's heartbeat_encode fills it


# ---- quantization: what the receiver would see ----------------------------------

_F32x6 = struct.Struct("<6f")
_F32x2 = struct.Struct("<2f")


def quantize_measurement(m: Measurement) -> Measurement:
    """What the receiver of ``encode_measurement(m)`` decodes, without the packet.

    Same float32 rounding of every field and the same heading -> quaternion -> yaw
    path as the wire (a test asserts equality with encode -> MavlinkReceiver on random
    inputs), at a tenth of its cost: the in-process mode calls it every tick for every vehicle.
    """
    if int(m.t_us) < 0:
        raise ValueError(f"negative time {m.t_us} us")
    half = 0.5 * wrap_pi(m.heading_rad)
    x, y, w, z, u, r = _F32x6.unpack(_F32x6.pack(m.x_m, m.y_m, math.cos(half), math.sin(half),
                                                 m.surge_mps, m.yaw_rate_rps))
    return Measurement(int(m.t_us), x, y, _heading_from_q((w, 0.0, 0.0, z)), u, r)


def quantize_setpoint(sp: Setpoint) -> Setpoint:
    """What the receiver of ``encode_setpoint(sp, ...)`` decodes (float32, whole ms)."""
    vx, yaw_rate = _F32x2.unpack(_F32x2.pack(sp.surge_mps, sp.yaw_rate_rps))
    if not (math.isfinite(vx) and math.isfinite(yaw_rate)):
        raise ValueError("non-finite setpoint")
    return Setpoint(_ms_from_us(sp.t_us) * 1000, vx, yaw_rate)


# ---- geodetic mapping (flat earth around an origin) -----------------------------

def _global_from_local(x_m: float, y_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    # arc length [m] -> angle [rad] -> [deg]
    lat = lat0_deg + math.degrees(x_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(y_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, (lon + 180.0) % 360.0 - 180.0


def local_from_global(lat_e7: int, lon_e7: int, origin_lat_deg: float, origin_lon_deg: float
                      ) -> tuple[float, float]:
    """GLOBAL_POSITION_INT lat/lon [deg * 1e7] -> local (x North, y East) [m]."""
    dlat = lat_e7 * 1e-7 - origin_lat_deg                       # [deg * 1e7] -> [deg]
    dlon = (lon_e7 * 1e-7 - origin_lon_deg + 180.0) % 360.0 - 180.0
    x = math.radians(dlat) * EARTH_RADIUS_M                     # [deg] -> arc length [m]
    y = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))
    return x, y


def _int16(v: float) -> int:
    return max(-32768, min(32767, round(v)))


class MavlinkCodec:
    """Encoder for one MAVLink component (system id = vehicle id). Not thread safe.

    Every method returns one packet, framed by comms/mavlink_wire.py in this
    component's sequence (kept in ``mav``, a pymavlink MAVLink object, which also
    serves tests and tools as a raw encoder); tests/test_mavlink_wire.py asserts the
    bytes equal pymavlink's own ``MAVLink.send`` of the same message.
    """

    def __init__(self, system_id: int, component_id: int):
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad MAVLink ids {system_id}/{component_id}")
        self.system_id = system_id
        self.component_id = component_id
        self.mav = _mav.MAVLink(None, system_id, component_id)

    def _frame(self, layout: Layout, *fields) -> bytes:
        """One packet in this component's sequence (the bytes pymavlink would send)."""
        mav = self.mav
        packet = layout.frame(mav.seq, self.system_id, self.component_id, *fields)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(packet)
        return packet

    def encode_setpoint(self, sp: Setpoint, target_system: int) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, body frame, vx and yaw rate."""
        return self._frame(_SETPOINT, _ms_from_us(sp.t_us), 0.0, 0.0, 0.0,  # position: ignored
                           float(sp.surge_mps), 0.0, 0.0,     # vx = u_d [m/s] (body), vy = 0, vz
                           0.0, 0.0, 0.0, 0.0,                # acceleration, yaw: ignored
                           float(sp.yaw_rate_rps),            # yaw_rate = r_d [rad/s]
                           SETPOINT_TYPE_MASK, target_system, PLANT_COMPONENT, SETPOINT_FRAME)

    def encode_measurement(self, m: Measurement) -> bytes:
        """ODOMETRY: LOCAL_NED pose, BODY_FRD velocities, time_usec = sim time [us]."""
        t_us = int(m.t_us)
        if t_us < 0:
            raise ValueError(f"negative time {t_us} us")
        half = 0.5 * wrap_pi(m.heading_rad)  # roll = pitch = 0: q = [cos(psi/2), 0, 0, sin(psi/2)]
        return self._frame(_ODOMETRY, t_us, float(m.x_m), float(m.y_m), 0.0,
                           math.cos(half), 0.0, 0.0, math.sin(half),
                           float(m.surge_mps), _NAN, 0.0,     # vy = NaN: sway not measured
                           0.0, 0.0, float(m.yaw_rate_rps),
                           *_COV_UNKNOWN, *_COV_UNKNOWN,
                           _mav.MAV_FRAME_LOCAL_NED, _mav.MAV_FRAME_BODY_FRD,
                           0, _mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def encode_heartbeat(self, mav_type: int | str, is_plant: bool) -> bytes:
        """Plant: the vehicle (mav_type), generic autopilot, armed, guided. Otherwise the
        companion computer: MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID (mav_type unused)."""
        if isinstance(mav_type, str):
            if mav_type not in MAV_TYPES:
                raise ValueError(f"mav_type {mav_type!r} not one of {sorted(MAV_TYPES)}")
            mav_type = MAV_TYPES[mav_type]
        if is_plant:
            base_mode = (_mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _mav.MAV_MODE_FLAG_GUIDED_ENABLED
                         | _mav.MAV_MODE_FLAG_SAFETY_ARMED)
            kind = (mav_type, _mav.MAV_AUTOPILOT_GENERIC, base_mode)
        else:
            kind = (_mav.MAV_TYPE_ONBOARD_CONTROLLER, _mav.MAV_AUTOPILOT_INVALID, 0)
        return self._frame(_HEARTBEAT, 0, *kind, _mav.MAV_STATE_ACTIVE,  # custom_mode 0 first on the wire
                           _MAVLINK_VERSION)

    def encode_global_position(self, t_us: int, x_m: float, y_m: float, heading_rad: float,
                               vn_mps: float, ve_mps: float, origin_lat_deg: float,
                               origin_lon_deg: float, origin_alt_m: float, depth_m: float = 0.0) -> bytes:
        """GLOBAL_POSITION_INT. origin_alt_m is the AMSL altitude of the water surface at the
        origin (0 at sea); alt = origin_alt_m - depth_m, relative_alt = -depth_m (0 = surface)."""
        lat, lon = _global_from_local(x_m, y_m, origin_lat_deg, origin_lon_deg)
        hdg = _HDG_UNKNOWN if not math.isfinite(heading_rad) else \
            round(math.degrees(heading_rad % (2.0 * math.pi)) * 100.0) % 36000  # [rad] -> [cdeg] 0..35999
        return self._frame(
            _GLOBAL_POSITION, _ms_from_us(t_us),
            round(lat * 1e7), round(lon * 1e7),           # [deg] -> [deg * 1e7]
            round((origin_alt_m - depth_m) * 1000.0),     # AMSL [m] -> [mm]
            round(-depth_m * 1000.0),                     # above origin surface [m] -> [mm]
            _int16(vn_mps * 100.0), _int16(ve_mps * 100.0), 0,  # ground speed N, E, D [m/s] -> [cm/s]
            hdg)

    def encode_attitude(self, t_us: int, heading_rad: float, yaw_rate_rps: float) -> bytes:
        return self._frame(_ATTITUDE, _ms_from_us(t_us), 0.0, 0.0, wrap_pi(heading_rad),
                           0.0, 0.0, float(yaw_rate_rps))

    def encode_named_float(self, t_us: int, name: str, value: float) -> bytes:
        raw = name.encode("ascii") if name.isascii() and "\x00" not in name else b""
        if not 1 <= len(raw) <= 10:
            raise ValueError(f"NAMED_VALUE_FLOAT name must be 1-10 ASCII characters, got {name!r}")
        return self._frame(_NAMED_FLOAT, _ms_from_us(t_us), float(value), raw)  # wire: time, value, name


"""The flight controller's telemetry and identity messages, MAVLink units (docs/ground-stations.md).

A mixin of comms/mavlink_vehicle.py's VehicleCodec (``pack``, ``mav``, ``system_id``);
each unit conversion is commented where it happens.

Identity (AUTOPILOT_VERSION): this project's version (0.1.0, dev), the capabilities
the vehicle has (MAVLink 2, MISSION_INT, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED,
and PARAM_ENCODE_C_CAST: a parameter's value travels as a float holding the number,
ArduPilot's encoding, which the HEARTBEAT's autopilot field tells every client
already), uid = the system id (unique in a fleet). No FTP, no fences, no rally points.

Health (SYS_STATUS): the sensors the simulation has. Present, enabled and, while the
last sample is finite, healthy: the GNSS fix (GPS: the noisy position), the heading
and yaw-rate sensor as an AHRS (3D_GYRO, 3D_ACCEL, 3D_MAG, AHRS: the simulated AHRS
gives the heading and yaw rate; its accelerometers are not modelled apart), the
motor outputs (unhealthy in a failsafe), and the pre-arm check (healthy while arming
would be accepted). No battery is simulated: not present, voltage UINT16_MAX and
remaining -1 ("not sent", as MAVLink defines them).
"""
from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_codec import _global_from_local as global_from_local
from comms.mavlink_codec import _ms_from_us

CAPABILITIES = (_mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | _mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | _mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | _mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | _mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | _mav.FIRMWARE_VERSION_TYPE_DEV  # 0.1.0 dev
# SYS_STATUS bits of each simulated sensor (``sys_status``'s keys)
SENSOR_BITS = {
    "gps": _mav.MAV_SYS_STATUS_SENSOR_GPS,
    "ahrs": (_mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | _mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
             | _mav.MAV_SYS_STATUS_SENSOR_3D_MAG | _mav.MAV_SYS_STATUS_AHRS),
    "motors": _mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    "prearm": _mav.MAV_SYS_STATUS_PREARM_CHECK,
}
UINT16_UNKNOWN = 65535


class TelemetryEncoder:
    """Encoders of the telemetry a ground station reads (mixed into VehicleCodec)."""

    def sys_status(self, healthy: dict[str, bool], drops: int, frames: int) -> bytes:
        """SYS_STATUS: every sensor of SENSOR_BITS present and enabled, healthy as
        ``healthy[name]`` says; the drop rate of the link's datagrams."""
        present = 0
        health = 0
        for name, bits in SENSOR_BITS.items():
            present |= bits
            if healthy.get(name, False):
                health |= bits
        rate = min(10000, round(10000 * drops / frames)) if frames else 0  # [fraction] -> [c%]
        return self.pack(self.mav.sys_status_encode(
            present, present, health, 0, UINT16_UNKNOWN, -1, -1,  # load; battery: not sent
            rate, min(drops, UINT16_UNKNOWN), 0, 0, 0, 0))

    def autopilot_version(self) -> bytes:
        return self.pack(self.mav.autopilot_version_encode(
            CAPABILITIES, SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.system_id))

    def extended_sys_state(self) -> bytes:
        """EXTENDED_SYS_STATE: no VTOL; never airborne (on or in the water: "on ground",
        which MAVSDK reads as not in the air)."""
        return self.pack(self.mav.extended_sys_state_encode(
            _mav.MAV_VTOL_STATE_UNDEFINED, _mav.MAV_LANDED_STATE_ON_GROUND))

    def altitude(self, t_us: int, alt_amsl_m: float) -> bytes:
        """ALTITUDE of a vehicle at the surface (the SIL is planar: depth 0): AMSL the
        surface's, local and relative 0; terrain and bottom clearance unknown (NaN)."""
        nan = float("nan")
        return self.pack(self.mav.altitude_encode(int(t_us), alt_amsl_m, alt_amsl_m, 0.0, 0.0,
                                                  nan, nan))

    def system_time(self, boot_ms: int, unix_s: float | None = None) -> bytes:
        """SYSTEM_TIME: the wall clock (UNIX [s] -> [us]) and the boot clock [ms]."""
        unix_s = time.time() if unix_s is None else unix_s
        return self.pack(self.mav.system_time_encode(round(unix_s * 1e6), boot_ms % 2**32))

    def gps_raw(self, t_us: int, x_m: float, y_m: float, vn: float, ve: float, sigma_m: float,
                origin: tuple[float, float, float]) -> bytes:
        lat, lon = global_from_local(x_m, y_m, origin[0], origin[1])
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000  # [rad] -> [cdeg]
        return self.pack(self.mav.gps_raw_int_encode(
            int(t_us), _mav.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
            round(origin[2] * 1000.0), 100, UINT16_UNKNOWN,        # alt [m] -> [mm]; HDOP 1.0
            min(round(speed * 100.0), 65534), cog, 12,              # [m/s] -> [cm/s]
            0, min(round(sigma_m * 1000.0), 2**32 - 1)))            # h_acc [m] -> [mm]

    def gps_global_origin(self, t_us: int, lat_deg: float, lon_deg: float, alt_m: float) -> bytes:
        return self.pack(self.mav.gps_global_origin_encode(
            round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0), int(t_us)))

    def local_position(self, t_us: int, x_m: float, y_m: float, vn: float, ve: float) -> bytes:
        return self.pack(self.mav.local_position_ned_encode(_ms_from_us(t_us), x_m, y_m, 0.0,
                                                            vn, ve, 0.0))

    def vfr_hud(self, water_speed: float, vn: float, ve: float, heading_rad: float,
                throttle: float, alt_m: float) -> bytes:
        hdg = round(math.degrees(heading_rad % (2.0 * math.pi))) % 360   # [rad] -> [deg]
        return self.pack(self.mav.vfr_hud_encode(water_speed, math.hypot(vn, ve), hdg,
                                                 min(100, round(abs(throttle) * 100.0)),  # |thrust| [%]
                                                 alt_m, 0.0))

    def home_position(self, t_us: int, x_m: float, y_m: float,
                      origin: tuple[float, float, float]) -> bytes:
        lat, lon = global_from_local(x_m, y_m, origin[0], origin[1])
        return self.pack(self.mav.home_position_encode(
            round(lat * 1e7), round(lon * 1e7), round(origin[2] * 1000.0),  # [deg]->[1e7 deg], [m]->[mm]
            x_m, y_m, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t_us)))

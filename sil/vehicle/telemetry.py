"""The telemetry a ground station expects from a boat, made from the plant's sensors.

Positions are the noisy sensor sample (a simulated fix); ground velocity is the true
one (eq. 1 with the current: what GNSS measures to a few cm/s), so a GCS sees the
drift the current causes; the water speed (VFR_HUD airspeed) is the measured surge.
Sim time stamps every message (the ArduPilot face: its boot clock; SYSTEM_TIME also
carries the wall clock). Home is where the vehicle was first armed; the EKF origin
(GPS_GLOBAL_ORIGIN, and what LOCAL_POSITION_NED is relative to, on the ArduPilot face)
is where it was at boot. SYS_STATUS says which simulated sensors gave a finite sample
(comms/mavlink_telemetry.py), the motors unhealthy in a failsafe, the pre-arm check
healthy while arming would be accepted (``gate``: the face's refusal, if any).
"""
from __future__ import annotations

import math

from comms.mavlink_vehicle import VehicleCodec, global_from_local


class TelemetryMaker:
    def __init__(self, node, fc, scn, position_sigma_m: float, boot_us=None):
        self.node, self.fc = node, fc
        m = scn.mavlink
        self.origin = (m.origin_lat_deg, m.origin_lon_deg, m.origin_alt_m)
        self.sigma = position_sigma_m
        self.home: tuple[float, float] | None = None
        self.boot_us = boot_us    # None: stamps in sim time (our profile)
        self.gate = None          # the face (arm_refusal), set by the plant
        # ArduPilot face: LOCAL_POSITION_NED about the EKF origin, the position at boot
        self.ekf_origin = tuple(node.truth[:2]) if boot_us is not None else (0.0, 0.0)

    def ground_velocity(self) -> tuple[float, float]:
        """True velocity over ground, North and East [m/s] (eq. 1 plus the current)."""
        _, _, psi, u, v, _ = self.node.truth
        cn, ce = self.node.current
        c, s = math.cos(psi), math.sin(psi)
        return u * c - v * s + cn, u * s + v * c + ce

    def packets(self, codec: VehicleCodec, names) -> list[bytes]:
        out = []
        m = self.node.measurement()
        if self.boot_us is not None:
            m = m._replace(t_us=self.boot_us())
        state = self.fc.state
        if self.home is None and state.armed:
            self.home = (m.x_m, m.y_m)
        for name in names:
            if name == "HEARTBEAT":
                out.append(codec.vehicle_heartbeat(state.armed, state.mode.name, state.system_status))
            elif name == "ATTITUDE":
                out.append(codec.encode_attitude(m.t_us, m.heading_rad, m.yaw_rate_rps))
            elif name == "GPS_GLOBAL_ORIGIN":
                lat, lon = global_from_local(*self.ekf_origin, self.origin[0], self.origin[1])
                out.append(codec.gps_global_origin(m.t_us, lat, lon, self.origin[2]))
            elif name == "AUTOPILOT_VERSION":
                out.append(codec.autopilot_version())
            elif name == "SYS_STATUS":
                out.append(codec.sys_status(self.health(m), 0, 0))
            elif name == "EXTENDED_SYS_STATE":
                out.append(codec.extended_sys_state())
            elif name == "ALTITUDE":
                out.append(codec.altitude(m.t_us, self.origin[2]))
            elif name == "SYSTEM_TIME":
                out.append(codec.system_time(m.t_us // 1000))
            elif name == "ODOMETRY":
                out.append(codec.encode_measurement(m))
            elif name == "HOME_POSITION":
                hx, hy = self.home if self.home is not None else (0.0, 0.0)
                out.append(codec.home_position(m.t_us, hx, hy, self.origin))
            else:
                vn, ve = self.ground_velocity()
                if name == "GLOBAL_POSITION_INT":
                    out.append(codec.encode_global_position(m.t_us, m.x_m, m.y_m, m.heading_rad,
                                                            vn, ve, *self.origin))
                elif name == "GPS_RAW_INT":
                    out.append(codec.gps_raw(m.t_us, m.x_m, m.y_m, vn, ve, self.sigma, self.origin))
                elif name == "LOCAL_POSITION_NED":
                    ox, oy = self.ekf_origin
                    out.append(codec.local_position(m.t_us, m.x_m - ox, m.y_m - oy, vn, ve))
                elif name == "VFR_HUD":
                    limit = self.node.params.tau_u_max
                    out.append(codec.vfr_hud(m.surge_mps, vn, ve, m.heading_rad,
                                             self.node.thrust / limit, self.origin[2]))
        return out

    def home_global(self) -> tuple[int, int, float]:
        """Home as mission item 0 serves it: (lat [deg * 1e7], lon [deg * 1e7], AMSL alt
        [m]); before the first arming, the origin of the local frame (HOME_POSITION's too)."""
        hx, hy = self.home if self.home is not None else (0.0, 0.0)
        lat, lon = global_from_local(hx, hy, self.origin[0], self.origin[1])
        return round(lat * 1e7), round(lon * 1e7), self.origin[2]   # [deg] -> [deg * 1e7]

    def health(self, m) -> dict[str, bool]:
        """SYS_STATUS health of each simulated sensor (comms/mavlink_telemetry.py SENSOR_BITS)
        from sample ``m``, the motors and the pre-arm check."""
        fc = self.fc
        refusal = self.gate.arm_refusal() if self.gate is not None else None
        return {"gps": math.isfinite(m.x_m) and math.isfinite(m.y_m),
                "ahrs": math.isfinite(m.heading_rad) and math.isfinite(m.yaw_rate_rps),
                "motors": fc.state.failsafe is None,
                "prearm": refusal is None}

"""The SIL vehicle's flight controller as one object: state machine, parameter table
and setpoint guard (sil/vehicle/firmware), plus what the plant needs from them each tick.

Shared by the plant process (which adds MAVLink) and the in-process mode (which
calls it directly), so both go through the same arming, mode and guard rules and a
lockstep run stays equal to an in-process one. No I/O, no clock: time is passed in.

Parameters (names <= 16 characters, ranges inclusive; defaults from the scenario):
inner-loop gains, thruster limits, failsafe timeouts and action, the setpoint
envelope, and the ground-station telemetry rates.
"""
from __future__ import annotations

import dataclasses

from runtime.signals import Setpoint
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.firmware.params import ParamSpec, ParamTable
from sil.vehicle.firmware.setpoint_guard import Envelope, setpoint_drop_reason
from sil.vehicle.firmware.state import FailsafeConfig, Mode, VehicleState

FAILSAFE_ACTIONS = ("hold", "disarm")   # FS_ACTION 0, 1
# ground-station streams: parameter name -> MAVLink message
TELEMETRY_PARAMS = {"TEL_HB_HZ": "HEARTBEAT", "TEL_SYS_HZ": "SYS_STATUS", "TEL_GPS_HZ": "GPS_RAW_INT",
                    "TEL_GPOS_HZ": "GLOBAL_POSITION_INT", "TEL_LPOS_HZ": "LOCAL_POSITION_NED",
                    "TEL_ATT_HZ": "ATTITUDE", "TEL_VFR_HZ": "VFR_HUD", "TEL_HOME_HZ": "HOME_POSITION"}


def param_specs(vehicle_id: int, gains: InnerLoopGains, tau_u_max: float, tau_r_max: float,
                fw, telemetry: dict[str, float], wp_speed: float | None = None) -> list[ParamSpec]:
    """The table a GCS sees. ``fw``: the scenario's [firmware] section; ``telemetry``:
    default rate [Hz] per parameter name of TELEMETRY_PARAMS; ``wp_speed`` [m/s]: the
    ArduPilot face's WP_SPEED (its system id parameter is then MAV_SYSID, as Rover's)."""
    r = "REAL32"
    specs = [
        ParamSpec("SYSID_THISMAV" if wp_speed is None else "MAV_SYSID", "INT32", vehicle_id,
                  vehicle_id, vehicle_id, "", "MAVLink system id (= vehicle id; fixed by the scenario)"),
        ParamSpec("INL_K_U", r, gains.k_u, 1.0, 1e6, "N s/m", "inner loop surge-speed gain k_u"),
        ParamSpec("INL_K_R", r, gains.k_r, 1.0, 1e6, "N m s", "inner loop yaw-rate gain k_r"),
        ParamSpec("INL_DFILT_S", r, gains.tau_filter_s, 0.05, 60.0, "s",
                  "time constant of the setpoint-derivative filter"),
        ParamSpec("MOT_TAU_U_MAX", r, tau_u_max, 1.0, 1e7, "N", "surge thrust limit"),
        ParamSpec("MOT_TAU_R_MAX", r, tau_r_max, 1.0, 1e7, "N m", "yaw torque limit"),
        ParamSpec("FS_SP_TIMEOUT", r, fw.setpoint_timeout_s, 0.2, 60.0, "s",
                  "GUIDED: no valid setpoint for this long -> failsafe"),
        ParamSpec("FS_HB_TIMEOUT", r, fw.heartbeat_timeout_s, 1.0, 60.0, "s",
                  "GUIDED: no companion HEARTBEAT for this long -> failsafe"),
        ParamSpec("FS_ACTION", "INT32", FAILSAFE_ACTIONS.index(fw.failsafe_action), 0, 1, "",
                  "failsafe action: 0 HOLD, 1 HOLD and disarm"),
        ParamSpec("SP_U_MAX", r, fw.setpoint_max_surge_mps, 0.1, 20.0, "m/s",
                  "setpoints with |surge| above this are dropped"),
        ParamSpec("SP_R_MAX", r, fw.setpoint_max_yaw_rate_rps, 0.01, 10.0, "rad/s",
                  "setpoints with |yaw rate| above this are dropped"),
        ParamSpec("SP_MAX_AHEAD", r, fw.setpoint_max_ahead_s, 0.0, 10.0, "s",
                  "setpoints stamped further ahead of the vehicle clock are dropped"),
        ParamSpec("SP_MAX_AGE", r, fw.setpoint_max_age_s, 0.05, 60.0, "s",
                  "setpoints stamped further behind the vehicle clock are dropped"),
    ]
    specs += [ParamSpec(name, r, telemetry[name], 0.0, 50.0, "Hz", f"GCS rate of {msg}")
              for name, msg in TELEMETRY_PARAMS.items()]
    if wp_speed is not None:
        specs.append(ParamSpec("WP_SPEED", r, wp_speed, 0.1, 20.0, "m/s",
                               "GUIDED speed limit (ArduPilot Rover)"))
    return specs


class FlightController:
    """What the vehicle obeys: GUIDED setpoints that pass the guard, HOLD, or nothing.

    ``setpoint`` is the last accepted (u_d, r_d); ``references`` gives the inner loop
    its input. Parameter changes take effect through ``apply_params`` (the plant
    calls it at a tick boundary, so in lockstep a change applies at a defined tick).
    """

    def __init__(self, params: ParamTable):
        self.params = params
        self.state = VehicleState(self._failsafe_config())
        self.envelope = self._envelope()
        self.last_accepted_s: float | None = None
        self.setpoint = (0.0, 0.0)
        self.drops: dict[str, int] = {}   # setpoints the guard dropped, per reason (in-process)

    def _failsafe_config(self) -> FailsafeConfig:
        p = self.params
        return FailsafeConfig(p.get("FS_SP_TIMEOUT"), p.get("FS_HB_TIMEOUT"),
                              FAILSAFE_ACTIONS[int(p.get("FS_ACTION"))])

    def _envelope(self) -> Envelope:
        p = self.params
        return Envelope(p.get("SP_U_MAX"), p.get("SP_R_MAX"), p.get("SP_MAX_AHEAD"),
                        p.get("SP_MAX_AGE"))

    def apply_params(self) -> None:
        self.state.set_config(self._failsafe_config())
        self.envelope = self._envelope()

    def start_guided(self, t_s: float) -> None:
        """What the companion asks at start (arm, GUIDED), for modes without MAVLink."""
        self.state.arm(t_s)
        self.state.set_mode(Mode.GUIDED, t_s)

    def accept(self, sp: Setpoint, now_s: float) -> str | None:
        """Take a companion setpoint if the guard passes it; the drop reason otherwise.
        A dropped setpoint changes nothing (no stamp, value or filter is latched)."""
        t = sp.t_us * 1e-6
        reason = setpoint_drop_reason(t, sp.surge_mps, sp.yaw_rate_rps, now_s,
                                      self.last_accepted_s, self.envelope)
        if reason is None:
            self.last_accepted_s = t
            self.setpoint = (sp.surge_mps, sp.yaw_rate_rps)
            self.state.on_setpoint(now_s)
        return reason

    def references(self) -> tuple[float, float, bool]:
        """(u_ref [m/s], r_ref [rad/s], motors_on) for the inner loop now."""
        return self.state.references(*self.setpoint)

    def gains(self, base: InnerLoopGains) -> InnerLoopGains:
        p = self.params
        return dataclasses.replace(base, k_u=p.get("INL_K_U"), k_r=p.get("INL_K_R"),
                                   tau_filter_s=p.get("INL_DFILT_S"))

    def limits(self) -> tuple[float, float]:
        return self.params.get("MOT_TAU_U_MAX"), self.params.get("MOT_TAU_R_MAX")

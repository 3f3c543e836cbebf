"""The SIL vehicle's flight controller as one object: state machine, parameter table,
setpoint guard and station keeping (sil/vehicle/firmware), plus what the plant needs
from them each tick.

Shared by the plant process (which adds MAVLink) and the in-process mode (which
calls it directly), so both go through the same arming, mode and guard rules and a
lockstep run stays equal to an in-process one. No I/O, no clock: time is passed in.

Parameters (declared in sil/vehicle/firmware/parameters.py; start values from the
scenario): inner-loop gains, thruster limits, failsafe timeouts and action, the
setpoint envelope, the position hold's gains and radius, and the ground-station
telemetry rates.

Position hold: on a vehicle type whose stock firmware holds position in its hold mode
(``holds_position``: the submarine, ArduSub's POSHOLD), the flight controller keeps a
navigation estimate from every sensor sample the step hands ``references`` (position,
heading, surge, yaw rate, and the inner loop's sway estimate; never the truth), and
while armed in HOLD gives the inner loop the station-keeping references toward the
hold point: its estimated position on the first tick of the hold
(sil/vehicle/firmware/station_keeping.py). Elsewhere HOLD's references are zero: a
surface boat stops in the water and drifts, as Rover's HOLD leaves it.
"""
from __future__ import annotations

import dataclasses
from typing import Mapping

from runtime.signals import Measurement, Setpoint
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.firmware.parameters import BY_NAME, PARAMETERS, TELEMETRY_PARAMS
from sil.vehicle.firmware.params import ParamSpec, ParamTable
from sil.vehicle.firmware.setpoint_guard import Envelope, setpoint_drop_reason
from sil.vehicle.firmware.state import FailsafeConfig, Mode, VehicleState
from sil.vehicle.firmware.station_keeping import Estimate, HoldGains, hold_references, navigate

__all__ = ["FAILSAFE_ACTIONS", "TELEMETRY_PARAMS", "FlightController", "param_specs"]

FAILSAFE_ACTIONS = BY_NAME["FS_ACTION"].choices   # FS_ACTION 0, 1: "hold", "disarm"


def param_specs(face: str, start: Mapping[str, float | str]) -> list[ParamSpec]:
    """The table a GCS sees on a vehicle of profile ``face`` ("sil", or "ardupilot": the
    ArduPilot face, whose system id parameter is MAV_SYSID and which has WP_SPEED):
    that face's parameters as declared (sil/vehicle/firmware/parameters.py), in their
    order, each starting at ``start[name]`` (an enum's choice by name) or else at its
    declared default. A fixed parameter's range is its start value."""
    specs = []
    for p in PARAMETERS:
        if face not in p.faces:
            continue
        value = start.get(p.name, p.default)
        if p.choices and isinstance(value, str):
            value = p.choices.index(value)
        low, high = (value, value) if p.fixed else (p.low, p.high)
        specs.append(ParamSpec(p.name, p.kind, value, low, high, p.unit, p.text))
    return specs


class FlightController:
    """What the vehicle obeys: GUIDED setpoints that pass the guard, HOLD, or nothing.

    ``setpoint`` is the last accepted (u_d, r_d); ``references`` gives the inner loop
    its input. Parameter changes take effect through ``apply_params`` (the plant
    calls it at a tick boundary, so in lockstep a change applies at a defined tick).
    """

    def __init__(self, params: ParamTable, holds_position: bool = False):
        """``holds_position``: HOLD holds position (the vehicle type's stock firmware
        does: station_keeping.HOLDS_POSITION); else HOLD stops in the water."""
        self.params = params
        self.state = VehicleState(self._failsafe_config())
        self.envelope = self._envelope()
        self.last_accepted_s: float | None = None
        self.setpoint = (0.0, 0.0)
        self.drops: dict[str, int] = {}   # setpoints the guard dropped, per reason (in-process)
        self.holds_position = holds_position
        self.hold_gains = self._hold_gains() if holds_position else None
        self.estimate: Estimate | None = None        # navigation: p_hat, c_hat
        self.hold_point: tuple[float, float] | None = None   # while holding [m, NED]

    def _failsafe_config(self) -> FailsafeConfig:
        p = self.params
        return FailsafeConfig(p.get("FS_SP_TIMEOUT"), p.get("FS_HB_TIMEOUT"),
                              FAILSAFE_ACTIONS[int(p.get("FS_ACTION"))])

    def _envelope(self) -> Envelope:
        p = self.params
        return Envelope(p.get("SP_U_MAX"), p.get("SP_R_MAX"), p.get("SP_MAX_AHEAD"),
                        p.get("SP_MAX_AGE"))

    def _hold_gains(self) -> HoldGains:
        p = self.params
        return HoldGains(p.get("PH_SPEED_MAX"), p.get("PH_RADIUS"), p.get("PH_HDG_GAIN"),
                         p.get("PH_YAW_RATE_MAX"), p.get("PH_CUR_TAU"))

    def apply_params(self) -> None:
        self.state.set_config(self._failsafe_config())
        self.envelope = self._envelope()
        if self.holds_position:
            self.hold_gains = self._hold_gains()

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

    def references(self, sample: Measurement | None = None,
                   v_hat: float = 0.0) -> tuple[float, float, bool]:
        """(u_ref [m/s], r_ref [rad/s], motors_on) for the inner loop now, from the
        vehicle's sensor ``sample`` now and the inner loop's sway estimate ``v_hat``
        [m/s] (used only where HOLD holds position)."""
        if not self.holds_position:
            return self.state.references(*self.setpoint)
        if sample is not None:   # (t_us, x, y, psi, u, r)
            self.estimate = navigate(self.estimate, *sample, v_hat, self.hold_gains.current_tau_s)
        est = self.estimate
        if not self.state.holding or est is None:   # no estimate yet: stop in the water
            self.hold_point = None
            return self.state.references(*self.setpoint)
        if self.hold_point is None:
            self.hold_point = (est.x_m, est.y_m)
        u, r = hold_references(est, *self.hold_point, self.hold_gains,
                               self.envelope.u_max_mps, self.envelope.r_max_rps)
        return u, r, True

    def gains(self, base: InnerLoopGains) -> InnerLoopGains:
        p = self.params
        return dataclasses.replace(base, k_u=p.get("INL_K_U"), k_r=p.get("INL_K_R"),
                                   tau_filter_s=p.get("INL_DFILT_S"))

    def limits(self) -> tuple[float, float]:
        return self.params.get("MOT_TAU_U_MAX"), self.params.get("MOT_TAU_R_MAX")

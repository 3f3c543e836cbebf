"""The SIL vehicle's flight controller as one object: state machine, parameter table
and setpoint guard (sil/vehicle/firmware), plus what the plant needs from them each tick.

Shared by the plant process (which adds MAVLink) and the in-process mode (which
calls it directly), so both go through the same arming, mode and guard rules and a
lockstep run stays equal to an in-process one. No I/O, no clock: time is passed in.

Parameters (declared in sil/vehicle/firmware/parameters.py; start values from the
scenario): inner-loop gains, thruster limits, failsafe timeouts and action, the
setpoint envelope, and the ground-station telemetry rates.
"""
from __future__ import annotations

import dataclasses
from typing import Mapping

from runtime.signals import Setpoint
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.firmware.parameters import BY_NAME, PARAMETERS, TELEMETRY_PARAMS
from sil.vehicle.firmware.params import ParamSpec, ParamTable
from sil.vehicle.firmware.setpoint_guard import Envelope, setpoint_drop_reason
from sil.vehicle.firmware.state import FailsafeConfig, Mode, VehicleState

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

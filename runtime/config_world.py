"""Scenario sections [environment], [noise] and [faults]: the simulated sea current, the
sensors' noise, and the sensor faults a SIL run injects (docs/design.md section 8)."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from runtime.config_base import NonNeg, Pair, Section


class EnvironmentCfg(Section):
    current_mps: Pair = [0.2, 0.1]  # inertial (North, East), unknown to the autopilot


class NoiseCfg(Section):
    position_m: NonNeg = 0.3
    heading_deg: NonNeg = 0.5
    surge_mps: NonNeg = 0.02
    yaw_rate_dps: NonNeg = 0.2


class MeasurementFaultCfg(Section):
    """A forged sample: just before vehicle ``vehicle``'s measurement of tick ``tick`` its
    sensors send one more for the same tick, wrong as ``kind`` says: "non_finite" (NaN
    position), "envelope" (surge 1000 m/s), "jump" (10 km east of the true position),
    "future" (stamped 1000 ticks ahead). The autopilot's intake must drop and count it
    (autopilot/step.py) and use the genuine one, in every mode alike."""

    vehicle: Annotated[int, Field(ge=1, le=254)]
    tick: Annotated[int, Field(ge=1, le=10**9)]
    kind: Literal["non_finite", "envelope", "jump", "future"]


class FaultsCfg(Section):
    measurements: Annotated[list[MeasurementFaultCfg], Field(max_length=10_000)] = []

"""Scenario sections [environment] and [noise]: the simulated sea current and the
sensors' noise (docs/design.md section 8)."""
from __future__ import annotations

from runtime.config_base import NonNeg, Pair, Section


class EnvironmentCfg(Section):
    current_mps: Pair = [0.2, 0.1]  # inertial (North, East), unknown to the autopilot


class NoiseCfg(Section):
    position_m: NonNeg = 0.3
    heading_deg: NonNeg = 0.5
    surge_mps: NonNeg = 0.02
    yaw_rate_dps: NonNeg = 0.2

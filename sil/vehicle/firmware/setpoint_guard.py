"""Which companion setpoints the SIL vehicle obeys.

Pure and stateless: a setpoint (stamp t_stamp_s [s], surge speed u_d [m/s], yaw rate
r_d [rad/s]) is judged against the vehicle's clock now_s [s], the stamp of the last
accepted setpoint and an envelope. The caller advances last_accepted_s only when a
setpoint is accepted, so a rejected frame never changes what is accepted later: one
forged frame stamped far in the future (0xFFFFFFFF ms, or now + 10 s) is dropped as
"future" and cannot lock out the genuine sender.

Reasons, checked in this order (the first that applies is returned):
  "non_finite"  t_stamp_s, u_d or r_d is NaN or infinite
  "envelope"    |u_d| > u_max_mps or |r_d| > r_max_rps
  "future"      t_stamp_s > now_s + max_ahead_s
  "duplicate"   t_stamp_s == last_accepted_s
  "old"         t_stamp_s < last_accepted_s
  "stale"       t_stamp_s < now_s - max_age_s
"""
from __future__ import annotations

import math
from dataclasses import dataclass

REASONS = ("non_finite", "envelope", "future", "duplicate", "old", "stale")


@dataclass(frozen=True)
class Envelope:
    u_max_mps: float    # |u_d| <= u_max [m/s]
    r_max_rps: float    # |r_d| <= r_max [rad/s]
    max_ahead_s: float  # a stamp may be at most this far ahead of the vehicle's clock [s]
    max_age_s: float    # a stamp older than this behind the vehicle's clock is stale [s]

    def __post_init__(self) -> None:
        for name in ("u_max_mps", "r_max_rps", "max_ahead_s", "max_age_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ValueError(f"{name} = {v!r}: must be a number >= 0")


def setpoint_drop_reason(t_stamp_s: float, u_d: float, r_d: float, now_s: float,
                         last_accepted_s: float | None, env: Envelope) -> str | None:
    """None to accept the setpoint, else the first reason of the module table."""
    if not (math.isfinite(t_stamp_s) and math.isfinite(u_d) and math.isfinite(r_d)):
        return "non_finite"
    if abs(u_d) > env.u_max_mps or abs(r_d) > env.r_max_rps:
        return "envelope"
    if t_stamp_s > now_s + env.max_ahead_s:
        return "future"
    if last_accepted_s is not None:
        if t_stamp_s == last_accepted_s:
            return "duplicate"
        if t_stamp_s < last_accepted_s:
            return "old"
    if t_stamp_s < now_s - env.max_age_s:
        return "stale"
    return None

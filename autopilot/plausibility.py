"""Which measurements the autopilot may feed its observer (never latch a bad one).

A measurement from the vehicle is dropped, and counted by reason, when it is
non-finite, beyond the vehicle's envelope, stamped outside the ticks it can belong
to (before the last one it used, or further ahead than time has passed: a stamp at
the end of the run must not end it), or when its position jumped further than the
vehicle can move since the last accepted one. Pure: time is passed in.
"""
from __future__ import annotations

import math

from runtime.signals import Measurement

MAX_RANGE_M = 100_000.0     # from the local origin
MAX_SURGE_MPS = 20.0
MAX_YAW_RATE_RPS = 10.0
MAX_SPEED_MPS = 20.0        # over ground, current included
JUMP_SLACK_M = 10.0         # sensor noise and a fix's step on top of MAX_SPEED_MPS * dt
AHEAD_TICKS = 10            # a stamp may lead the ticks that passed by this many

_isfinite, _hypot = math.isfinite, math.hypot   # module-level names on the per-tick path


def measurement_drop_reason(m: Measurement, dt_us: int, last: Measurement | None,
                            max_tick: int) -> str | None:
    """None: use ``m``. Else "non_finite", "envelope", "tick" or "jump". ``max_tick``:
    the largest tick that can have come by now (the caller's clock)."""
    t_us, x, y, psi, u, r = m   # plain floats: this runs every tick of every vehicle
    # The common case in one test without calls: a value inside its bound is finite too
    # (NaN fails every comparison, an infinity its bound); a sample that fails it is
    # told apart by ``_value_reason``.
    if not (-MAX_RANGE_M <= x <= MAX_RANGE_M and -MAX_RANGE_M <= y <= MAX_RANGE_M
            and -MAX_SURGE_MPS <= u <= MAX_SURGE_MPS
            and -MAX_YAW_RATE_RPS <= r <= MAX_YAW_RATE_RPS and _isfinite(psi)):
        return _value_reason(x, y, psi, u, r)
    tick = t_us // dt_us
    if last is None:
        return "tick" if tick <= -1 or tick > max_tick or t_us < 0 else None
    last_t_us, last_x, last_y = last[0], last[1], last[2]
    if tick <= last_t_us // dt_us or tick > max_tick or t_us < 0:
        return "tick"
    dt_s = (t_us - last_t_us) * 1e-6
    if _hypot(x - last_x, y - last_y) > JUMP_SLACK_M + MAX_SPEED_MPS * dt_s:
        return "jump"
    return None


def _value_reason(x: float, y: float, psi: float, u: float, r: float) -> str:
    """Why values outside the envelope test are dropped: "non_finite" before "envelope"."""
    isfinite = math.isfinite
    if not (isfinite(x) and isfinite(y) and isfinite(psi) and isfinite(u) and isfinite(r)):
        return "non_finite"
    return "envelope"

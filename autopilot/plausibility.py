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


def measurement_drop_reason(m: Measurement, dt_us: int, last: Measurement | None,
                            max_tick: int) -> str | None:
    """None: use ``m``. Else "non_finite", "envelope", "tick" or "jump". ``max_tick``:
    the largest tick that can have come by now (the caller's clock)."""
    isfinite = math.isfinite   # written out: this runs every tick of every vehicle
    if not (isfinite(m.x_m) and isfinite(m.y_m) and isfinite(m.heading_rad)
            and isfinite(m.surge_mps) and isfinite(m.yaw_rate_rps)):
        return "non_finite"
    if abs(m.x_m) > MAX_RANGE_M or abs(m.y_m) > MAX_RANGE_M or abs(m.surge_mps) > MAX_SURGE_MPS \
            or abs(m.yaw_rate_rps) > MAX_YAW_RATE_RPS:
        return "envelope"
    tick = m.t_us // dt_us
    last_tick = -1 if last is None else last.t_us // dt_us
    if tick <= last_tick or tick > max_tick or m.t_us < 0:
        return "tick"
    if last is not None:
        dt_s = (m.t_us - last.t_us) * 1e-6
        if math.hypot(m.x_m - last.x_m, m.y_m - last.y_m) > JUMP_SLACK_M + MAX_SPEED_MPS * dt_s:
            return "jump"
    return None

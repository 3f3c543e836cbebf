"""The two signals that cross the autopilot-plant boundary, in SI units and NED.

They are what MAVLink carries (ODOMETRY and SET_POSITION_TARGET_LOCAL_NED); the
MAVLink adapter converts, nothing else does. Time is sim time in integer
microseconds (MAVLink's ``time_usec``), so ticks never drift.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple


class Measurement(NamedTuple):
    """What the vehicle senses at ``t_us``: no sway and no current (Property 2)."""

    t_us: int
    x_m: float           # North [m]
    y_m: float           # East [m]
    heading_rad: float   # from North toward East [rad]
    surge_mps: float     # speed through the water, body x [m/s]
    yaw_rate_rps: float  # [rad/s]


class Setpoint(NamedTuple):
    """Inner-loop references computed at ``t_us`` (body frame)."""

    t_us: int
    surge_mps: float     # u_d [m/s]
    yaw_rate_rps: float  # r_d [rad/s]


# Built from a tuple of their fields on the per-tick path: the same objects, without
# the NamedTuple constructor's Python-level call (``setpoint_of((t_us, u_d, r_d))``).
setpoint_of = partial(tuple.__new__, Setpoint)
measurement_of = partial(tuple.__new__, Measurement)

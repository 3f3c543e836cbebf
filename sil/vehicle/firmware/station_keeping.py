"""Station keeping: the position hold of the SIL flight controller on a vehicle whose
stock firmware holds position in its hold mode (the submarine: ArduSub's POSHOLD).

Pure: functions of explicit arguments, no clock, no I/O, no randomness; time is the
sample's integer microsecond stamp of sim time. Frames and units: local NED [m] (x
North, y East), heading psi [rad] from North toward East, body frame x forward, y
starboard; speeds [m/s], yaw rate [rad/s].

What it reads: only the vehicle's own sensor sample (noisy position x, y, heading psi,
surge through the water u, yaw rate r; what the plant gives the flight controller)
and the inner loop's sway estimate v_hat (eq. 6c, from the measured surge and yaw
rate: no sway sensor). Never the truth, never the current: the current is estimated.

1. Navigation (``navigate``), on every sample in every mode, as ArduSub's EKF runs
   whatever the mode, so the current estimate has converged when a hold starts. A
   kinematic observer of the form of eq. (6a-b), critically damped (both poles at
   -w, w = 1 / PH_CUR_TAU):

       e      = sat(p - p_hat, E_MAX_M)                 innovation, norm clipped
       p_hat += dt (R(psi) (u, v_hat) + c_hat + 2 w e)
       c_hat += dt w^2 e,  |c_hat| clipped to C_MAX_MPS

   with R(psi) (u, v) = (u cos psi - v sin psi, u sin psi + v cos psi) and dt the time
   since the last valid sample (at most DT_MAX_S). c_hat is the estimated current and
   R(psi) (u, v_hat) + c_hat the estimated ground velocity (the drift when stopped in
   the water). A sample is invalid (and changes nothing) when a value is non-finite,
   |x| or |y| > POS_MAX_M, |u| or |v_hat| > U_MAX_MPS or |r| > R_MAX_RPS. One wild but
   valid sample weighs as one E_MAX_M off: it moves p_hat from its dead reckoning by at
   most 2 w dt E_MAX_M and c_hat by at most w^2 dt E_MAX_M; only samples that stay more
   than E_MAX_M from p_hat for REACQUIRE_S restart p_hat at the sample (the estimate,
   not the sensors, was wrong: e.g. it started from a bad first sample).

2. Hold (``hold_references``): the vehicle is underactuated (surge force and yaw
   torque; sway is not actuated), so it turns toward where it must go through the
   water and surges along its heading. With h the hold point (p_hat when the hold
   began) and d = h - p_hat:

       v_g   = PH_SPEED_MAX d / max(|d|, PH_RADIUS)    wanted ground velocity
       w     = v_g - c_hat                              wanted velocity through the water
       psi_d = atan2(w_y, w_x)                          heading along w
       u_d   = sat(w . (cos psi, sin psi), U)           U = SP_U_MAX
       r_d   = sat(PH_HDG_GAIN s wrap(psi_d - psi), R)  R = min(PH_YAW_RATE_MAX, SP_R_MAX)
       s     = min(1, max(0, |w| / W_STILL_MPS - 1))    turning weight

   Beyond PH_RADIUS the vehicle turns toward the hold point and approaches at
   PH_SPEED_MAX over ground; inside it the approach speed falls in proportion to the
   distance, so at the hold point w = -c_hat: the vehicle heads into the drift and its
   surge |c_hat| cancels the current; the small position term trims the heading
   (crabbing back across the current) and the surge (along it). A negative u_d (the
   target behind) backs the vehicle while it turns. The weight s keeps a vehicle that
   wants almost no water speed (little current, close to the point) from turning
   after the noise of its estimate: below W_STILL_MPS it keeps its heading and the
   surge alone corrects the error along it (with no current there is no drift to
   hold against, and no smooth time-invariant law makes a point asymptotically stable
   for an underactuated hull: Brockett's condition), and it turns at full gain from
   2 W_STILL_MPS on. |u_d| <= SP_U_MAX and
   |r_d| <= SP_R_MAX always: the references stay inside the setpoint envelope.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

# the vehicle types whose stock firmware holds position in the hold mode: ArduSub's
# POSHOLD does; ArduPilot Rover's HOLD stops the motors and a boat drifts
HOLDS_POSITION = {"submarine": True, "surface_boat": False}

E_MAX_M = 3.0         # innovation norm clip [m] (10 sigma of the 0.3 m position noise)
C_MAX_MPS = 2.0       # current estimate norm clip [m/s] (faster than the hull can hold)
DT_MAX_S = 1.0        # longest step of the observer [s]
REACQUIRE_S = 5.0     # samples this long beyond E_MAX_M restart the estimate [s]
POS_MAX_M = 1e6       # a position beyond 1000 km of the origin is not a sample [m]
U_MAX_MPS = 20.0      # a speed beyond this is not a sample [m/s] (SP_U_MAX's range)
R_MAX_RPS = 10.0      # a yaw rate beyond this is not a sample [rad/s] (SP_R_MAX's range)
W_STILL_MPS = 0.05    # below this wanted water speed the vehicle does not turn [m/s]
_DT_MAX_US = round(DT_MAX_S * 1e6)          # the same two in the samples' unit [us]
_REACQUIRE_US = round(REACQUIRE_S * 1e6)


class HoldGains(NamedTuple):
    """The PH_* parameters (sil/vehicle/firmware/parameters.py)."""
    speed_max_mps: float      # PH_SPEED_MAX: approach speed over ground [m/s]
    radius_m: float           # PH_RADIUS: inside it the approach speed falls linearly [m]
    heading_gain_per_s: float  # PH_HDG_GAIN: yaw-rate reference per rad of error [1/s]
    yaw_rate_max_rps: float   # PH_YAW_RATE_MAX [rad/s]
    current_tau_s: float      # PH_CUR_TAU: time constant of the current estimate [s]


class Estimate(NamedTuple):
    """The navigation estimate after the last valid sample."""
    t_us: int           # stamp of the last valid sample [us of sim time]
    x_m: float          # p_hat, North [m]
    y_m: float          # p_hat, East [m]
    cx_mps: float       # c_hat, North [m/s]
    cy_mps: float       # c_hat, East [m/s]
    heading_rad: float  # psi of the last valid sample [rad]
    far_since_us: int = -1   # first of the samples now beyond E_MAX_M (-1: none)


# navigate's per-sample path: module-level names, and the estimate built as its tuple
# (the same fields; NamedTuple's own constructor costs a Python-level call more)
_isfinite, _hypot, _cos, _sin = math.isfinite, math.hypot, math.cos, math.sin
_estimate = partial(tuple.__new__, Estimate)


def _clip_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x, y) if n <= limit else (x * limit / n, y * limit / n)


def _clip(v: float, limit: float) -> float:
    return limit if v > limit else (-limit if v < -limit else v)


def navigate(est: Estimate | None, t_us: int, x: float, y: float, psi: float, u: float,
             r: float, v_hat: float, current_tau_s: float) -> Estimate | None:
    """The estimate after sample (t_us, x, y, psi, u, r) and sway estimate v_hat; the
    first valid sample starts it (p_hat = p, c_hat = 0); an invalid one changes nothing.
    Written with plain locals and no helper calls (it runs every tick of every vehicle)."""
    # the module's sample rule in one test: a value inside its bound is finite too (NaN
    # fails every comparison, an infinity its bound), so only psi needs isfinite
    if not (-POS_MAX_M <= x <= POS_MAX_M and -POS_MAX_M <= y <= POS_MAX_M
            and -U_MAX_MPS <= u <= U_MAX_MPS and -U_MAX_MPS <= v_hat <= U_MAX_MPS
            and -R_MAX_RPS <= r <= R_MAX_RPS and _isfinite(psi)):
        return est
    if est is None:
        return _estimate((t_us, x, y, 0.0, 0.0, psi, -1))
    t0_us, px, py, cx, cy, _, far0_us = est   # p_hat, c_hat
    step_us = t_us - t0_us                    # clamped to [0, DT_MAX_S]
    dt = (0 if step_us < 0 else (_DT_MAX_US if step_us > _DT_MAX_US else step_us)) * 1e-6
    ex, ey = x - px, y - py
    far_since = -1
    if _hypot(ex, ey) > E_MAX_M:
        far_since = far0_us if far0_us >= 0 else t_us
        if t_us - far_since >= _REACQUIRE_US:
            return _estimate((t_us, x, y, cx, cy, psi, -1))
        ex, ey = _clip_norm(ex, ey, E_MAX_M)
    w = 1.0 / current_tau_s
    c, s = _cos(psi), _sin(psi)
    vx = u * c - v_hat * s + cx + 2.0 * w * ex
    vy = u * s + v_hat * c + cy + 2.0 * w * ey
    cx, cy = cx + dt * w * w * ex, cy + dt * w * w * ey
    n = _hypot(cx, cy)   # |c_hat| clipped to C_MAX_MPS, as _clip_norm does
    if n > C_MAX_MPS:
        cx, cy = cx * C_MAX_MPS / n, cy * C_MAX_MPS / n
    return _estimate((t_us, px + dt * vx, py + dt * vy, cx, cy, psi, far_since))


def hold_references(est: Estimate, hold_x_m: float, hold_y_m: float, gains: HoldGains,
                    u_max_mps: float, r_max_rps: float) -> tuple[float, float]:
    """(u_d [m/s], r_d [rad/s]) holding (hold_x_m, hold_y_m) from estimate ``est``,
    |u_d| <= u_max_mps (SP_U_MAX), |r_d| <= min(PH_YAW_RATE_MAX, r_max_rps) (SP_R_MAX)."""
    g, psi = gains, est.heading_rad
    dx, dy = hold_x_m - est.x_m, hold_y_m - est.y_m
    scale = g.speed_max_mps / max(math.hypot(dx, dy), g.radius_m)
    wx, wy = scale * dx - est.cx_mps, scale * dy - est.cy_mps
    c, s = math.cos(psi), math.sin(psi)
    along = wx * c + wy * s
    err = math.atan2(wy * c - wx * s, along)       # wrap(psi_d - psi) in [-pi, pi]
    weight = min(1.0, max(0.0, math.hypot(wx, wy) / W_STILL_MPS - 1.0))
    return (_clip(along, u_max_mps),
            _clip(g.heading_gain_per_s * weight * err, min(g.yaw_rate_max_rps, r_max_rps)))

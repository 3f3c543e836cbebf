"""Observer of the ocean current and the sway speed, paper eq. (6).

    (6a) p_hat_dot  = R(psi) [u_r, v_hat_r]' + v_hat_c,xy + K_p (p - p_hat)
    (6b) v_hat_c,xy_dot = K_c (p - p_hat)
    (6c) v_hat_r_dot = -(m_u/m_v) u_r r - d_v(v_hat_r) v_hat_r / m_v

Inputs are what the vehicle measures (Property 2): position p = (x, y) [m, NED],
heading psi [rad], surge speed through the water u_r [m/s], yaw rate r [rad/s].
State ``(x_hat, y_hat, v_cx_hat, v_cy_hat, v_r_hat)``: the current estimate is in
the inertial frame [m/s]; v_r_hat is the body-frame sway estimate [m/s].

Discretization: forward Euler over one control period with the inputs held
(zero-order hold). At 10 Hz with K_p = 1/s, K_c = 0.2/s^2 the discrete poles sit
at |z| < 0.93, well inside the unit circle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

ObserverState = tuple[float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class ObserverGains:
    """Diagonal gains K_p = diag(k_px, k_py) [1/s] and K_c = diag(k_cx, k_cy) [1/s^2]."""

    k_px: float
    k_py: float
    k_cx: float
    k_cy: float


@dataclass(frozen=True, slots=True)
class SwayModel:
    """The model terms eq. (6c) needs: m_u, m_v [kg], Y_v [kg/s], Y_|v|v [kg/m]."""

    m_u: float
    m_v: float
    Y_v: float
    Y_vv: float

    @classmethod
    def from_vehicle(cls, vehicle) -> "SwayModel":
        return cls(vehicle.m_u, vehicle.m_v, vehicle.Y_v, vehicle.Y_vv)


def initial_observer_state(x: float, y: float) -> ObserverState:
    """Start at the first measured position with zero current and sway."""
    return (x, y, 0.0, 0.0, 0.0)


def observer_rates(est: ObserverState, x: float, y: float, psi: float, u_r: float,
                   r: float, gains: ObserverGains, model: SwayModel) -> ObserverState:
    """Right-hand side of eqs. (6a)-(6c)."""
    x_hat, y_hat, vcx, vcy, v_hat = est
    c, s = math.cos(psi), math.sin(psi)
    ex, ey = x - x_hat, y - y_hat
    return (
        u_r * c - v_hat * s + vcx + gains.k_px * ex,
        u_r * s + v_hat * c + vcy + gains.k_py * ey,
        gains.k_cx * ex,
        gains.k_cy * ey,
        sway_rate(v_hat, u_r, r, model),
    )


def sway_rate(v_hat: float, u_r: float, r: float, model: SwayModel) -> float:
    """Eq. (6c): d v_hat_r / dt = (-m_u u_r r - d_v(v_hat_r) v_hat_r) / m_v  [m/s^2]."""
    d_v = -model.Y_v - model.Y_vv * abs(v_hat)
    return (-model.m_u * u_r * r - d_v * v_hat) / model.m_v


def observer_step(est: ObserverState, x: float, y: float, psi: float, u_r: float,
                  r: float, gains: ObserverGains, model: SwayModel,
                  dt: float) -> ObserverState:
    """Advance eq. (6) by dt [s] (forward Euler, inputs held)."""
    d = observer_rates(est, x, y, psi, u_r, r, gains, model)
    return tuple(a + dt * b for a, b in zip(est, d))


def current_in_body(vcx: float, vcy: float, psi: float) -> tuple[float, float]:
    """v_hat_c = R(psi)' v_hat_c,xy: the current estimate in the body frame [m/s]."""
    c, s = math.cos(psi), math.sin(psi)
    return c * vcx + s * vcy, -s * vcx + c * vcy


def surge_from_ground_velocity(vn: float, ve: float, psi: float, vcx_hat: float,
                               vcy_hat: float) -> float:
    """Surge through the water for eq. (6) when the vehicle reports only its velocity
    over ground (a stock boat): u_r = [cos psi, sin psi] (v_ground - v_c_hat)  [m/s].

    What it does to the observer: in (6a) the predicted velocity along the heading h
    becomes h'v_ground, measured, so the along-heading component of v_c_hat no longer
    enters the position prediction; (6b) still integrates K_c (p - p_hat), and p_hat
    tracks p along h through K_p alone. The current is then observable only across
    the heading (through v_hat_r and the n-component of v_c_hat), and its along-heading
    component only through heading changes (turns): Property 2's setting no longer
    holds, convergence is slower and rests on the path turning. On a straight leg the
    along-heading current error is held, not corrected; u_r itself is as good as
    h'(v_ground) and the current estimate's along-heading error.
    """
    c, s = math.cos(psi), math.sin(psi)
    return c * (vn - vcx_hat) + s * (ve - vcy_hat)

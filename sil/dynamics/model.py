"""Vehicle model of the paper, eqs. (1)-(2), with a constant inertial current.

State ``(x, y, psi, u_r, v_r, r)``: position in the local NED frame [m] (x North,
y East), heading psi [rad] (from North, positive toward East), surge and sway speed
relative to the water [m/s] and yaw rate [rad/s]. Input ``tau = (tau_u, tau_r)``:
surge force [N] and yaw torque [N m]. ``current = (v_cx, v_cy)``: ocean current in
the inertial frame [m/s], constant and irrotational (paper Sec. 2.1, eq. 5).

NED with yaw about the down axis is right-handed, so eqs. (1a)-(1c) hold verbatim.

Everything here is pure: floats in, floats out, no numpy on the per-step path
(scalar math in plain Python is several times faster on a 6-element state).
"""
from __future__ import annotations

import math

from runtime.vehicle import VehicleParams

State = tuple[float, float, float, float, float, float]
_cos, _sin = math.cos, math.sin   # module-level names on the per-step path


def derivatives(state: State, tau: tuple[float, float], current: tuple[float, float],
                params: VehicleParams) -> State:
    """Time derivative of the state, eqs. (1) and (2).

    (1a-b) with (5): p_dot = R(psi) v_r + v_c,xy   (current in the inertial frame)
    (1c)           psi_dot = r
    (2a) m_u u_r_dot = tau_u + m_v v_r r - d_u(u_r) u_r
    (2b) m_v v_r_dot = -m_u u_r r - d_v(v_r) v_r
    (2c) m_r r_dot   = tau_r + m_uv u_r v_r - d_r(r) r
    """
    _, _, psi, u_r, v_r, r = state
    tau_u, tau_r = tau
    return _rates(psi, u_r, v_r, r, tau_u, tau_r, current[0], current[1], params.rates_terms)


def _rates(psi: float, u_r: float, v_r: float, r: float, tau_u: float, tau_r: float,
           c_x: float, c_y: float, k: tuple[float, ...]) -> State:
    """``derivatives`` on plain floats (no position: nothing in eqs. (1)-(2) reads it)
    and the model's terms ``k`` (``VehicleParams.rates_terms``), as RK4's stages call it."""
    m_u, m_v, m_r, m_uv, d_u0, d_v0, d_r0, X_uu, Y_vv, N_rr = k
    c, s = _cos(psi), _sin(psi)
    d_u = d_u0 - X_uu * abs(u_r)   # d_u0 = -X_u, and so on: the same floats
    d_v = d_v0 - Y_vv * abs(v_r)
    d_r = d_r0 - N_rr * abs(r)
    return (
        u_r * c - v_r * s + c_x,
        u_r * s + v_r * c + c_y,
        r,
        (tau_u + m_v * v_r * r - d_u * u_r) / m_u,
        (-m_u * u_r * r - d_v * v_r) / m_v,
        (tau_r + m_uv * u_r * v_r - d_r * r) / m_r,
    )


def rk4_step(state: State, tau: tuple[float, float], current: tuple[float, float],
             params: VehicleParams, dt: float) -> State:
    """One classical Runge-Kutta step of ``derivatives`` with tau held over [t, t+dt].

    Written out component by component: the generator-expression form costs twice as
    much on a 6-element state (measured) and gives the same floats (a test compares)."""
    x, y, psi, u, v, r = state
    h = 0.5 * dt
    # The derivatives do not depend on the position (a uniform current): the stages
    # pass only psi, u, v, r (``_rates``), not the x + h a1, ... that nothing reads.
    tu, tr = tau
    cx, cy = current
    p = params.rates_terms
    a1, b1, c1, d1, e1, f1 = _rates(psi, u, v, r, tu, tr, cx, cy, p)
    a2, b2, c2, d2, e2, f2 = _rates(psi + h * c1, u + h * d1, v + h * e1, r + h * f1,
                                    tu, tr, cx, cy, p)
    a3, b3, c3, d3, e3, f3 = _rates(psi + h * c2, u + h * d2, v + h * e2, r + h * f2,
                                    tu, tr, cx, cy, p)
    a4, b4, c4, d4, e4, f4 = _rates(psi + dt * c3, u + dt * d3, v + dt * e3, r + dt * f3,
                                    tu, tr, cx, cy, p)
    w = dt / 6.0
    return (x + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4), y + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
            psi + w * (c1 + 2.0 * c2 + 2.0 * c3 + c4), u + w * (d1 + 2.0 * d2 + 2.0 * d3 + d4),
            v + w * (e1 + 2.0 * e2 + 2.0 * e3 + e4), r + w * (f1 + 2.0 * f2 + 2.0 * f3 + f4))

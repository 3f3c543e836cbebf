"""Inner loop of the vehicle (paper Sec. 6) as the plant's low-level autopilot runs it.

    tau_u = -k_u (u_r - u_d) + d_u(u_d) u_d - m_v v_hat_r r + m_u u_d_dot
    tau_r = -k_r (r - r_d)   + d_r(r_d) r_d - m_uv u_r v_hat_r + m_r r_d_dot

followed by thruster saturation. u_d_dot and r_d_dot come from a first-order
filtered derivative of the (piecewise constant, noisy) setpoints: raw differences
would saturate the thrusters at every setpoint update (docs/vehicles.md section C).

The low-level autopilot has no sway sensor either (Property 2): it integrates its
own open-loop sway model, the same eq. (6c) the outer-loop observer uses, from its
measured surge speed and yaw rate.
"""
from __future__ import annotations

from dataclasses import dataclass

from runtime.vehicle import VehicleParams


@dataclass(frozen=True, slots=True)
class InnerLoopGains:
    k_u: float          # surge speed gain [N s/m]
    k_r: float          # yaw-rate gain [N m s]
    tau_filter_s: float  # time constant of the setpoint-derivative filter [s]


def filtered_derivative(filtered: float, setpoint: float, tau_s: float,
                        dt: float) -> tuple[float, float]:
    """First-order filter y' = (x - y)/tau; returns (y after dt, its derivative at t).

    The derivative (x - y)/tau is the filtered setpoint rate used as u_d_dot, r_d_dot.
    """
    rate = (setpoint - filtered) / tau_s
    return filtered + dt * rate, rate


def sway_estimate_rate(params: VehicleParams, u_r: float, r: float, v_hat: float) -> float:
    """Eq. (6c): v_hat_dot = -(m_u/m_v) u_r r - d_v(v_hat) v_hat / m_v  [m/s^2]."""
    p = params
    d_v = -p.Y_v - p.Y_vv * abs(v_hat)
    m_v = p.m - p.Y_vdot
    return (-(p.m - p.X_udot) * u_r * r - d_v * v_hat) / m_v


def inner_loop_torques(params: VehicleParams, gains: InnerLoopGains,
                       u_r: float, r: float, v_hat: float,
                       u_d: float, r_d: float, u_d_dot: float,
                       r_d_dot: float) -> tuple[float, float]:
    """Sec. 6 inner-loop law, before saturation: (tau_u [N], tau_r [N m])."""
    p = params
    m_u, m_v, m_r = p.m - p.X_udot, p.m - p.Y_vdot, p.I_z - p.N_rdot
    d_u_d = -p.X_u - p.X_uu * abs(u_d)
    d_r_d = -p.N_r - p.N_rr * abs(r_d)
    tau_u = -gains.k_u * (u_r - u_d) + d_u_d * u_d - m_v * v_hat * r + m_u * u_d_dot
    tau_r = -gains.k_r * (r - r_d) + d_r_d * r_d - (m_u - m_v) * u_r * v_hat + m_r * r_d_dot
    return tau_u, tau_r


def saturate(tau_u: float, tau_r: float, params: VehicleParams) -> tuple[float, float, bool]:
    """Thruster saturation |tau_u| <= tau_u_max, |tau_r| <= tau_r_max; flag if clipped."""
    lu, lr = params.tau_u_max, params.tau_r_max
    cu = lu if tau_u > lu else (-lu if tau_u < -lu else tau_u)
    cr = lr if tau_r > lr else (-lr if tau_r < -lr else tau_r)
    return cu, cr, (cu != tau_u or cr != tau_r)


def inner_loop_step(params: VehicleParams, gains: InnerLoopGains, u_m: float, r_m: float,
                    v_hat: float, u_filt: float, r_filt: float, u_d: float, r_d: float,
                    dt: float) -> tuple[float, float, bool, float, float, float]:
    """One plant step of the low-level autopilot, fused for speed (the simulator's
    hottest call): the filtered derivatives, the Sec. 6 law, saturation and the
    eq. (6c) sway update, exactly as ``filtered_derivative``, ``inner_loop_torques``,
    ``saturate`` and ``sway_estimate_rate`` compute them (a test asserts equality).

    Returns (tau_u [N], tau_r [N m], saturated, u_filt, r_filt, v_hat) after dt.
    """
    p, g = params, gains
    m_u, m_v, m_r, m_uv, d_u0, d_v0, d_r0, X_uu, Y_vv, N_rr = p.rates_terms
    tau_filter_s = g.tau_filter_s
    u_d_dot = (u_d - u_filt) / tau_filter_s
    r_d_dot = (r_d - r_filt) / tau_filter_s
    tau_u = (-g.k_u * (u_m - u_d) + (d_u0 - X_uu * abs(u_d)) * u_d - m_v * v_hat * r_m
             + m_u * u_d_dot)
    tau_r = (-g.k_r * (r_m - r_d) + (d_r0 - N_rr * abs(r_d)) * r_d
             - m_uv * u_m * v_hat + m_r * r_d_dot)
    lu, lr = p.tau_u_max, p.tau_r_max
    cu = lu if tau_u > lu else (-lu if tau_u < -lu else tau_u)
    cr = lr if tau_r > lr else (-lr if tau_r < -lr else tau_r)
    v_rate = (-m_u * u_m * r_m - (d_v0 - Y_vv * abs(v_hat)) * v_hat) / m_v
    return (cu, cr, cu != tau_u or cr != tau_r, u_filt + dt * u_d_dot, r_filt + dt * r_d_dot,
            v_hat + dt * v_rate)

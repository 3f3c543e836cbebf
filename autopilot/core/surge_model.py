"""A model of a vehicle's surge response to its speed command: the surge through the
water eq. (6) needs, predicted where no sensor measures it (a stock boat).

    d u_hat / dt = (sat(K u_d) - u_hat) / T_u,     sat(w) = max(-cap, min(cap, w))

u_d [m/s]: the commanded surge, as the node sent it (the boat's speed loop follows it);
T_u [s]: the time constant of the boat's closed speed loop; K: its steady-state gain;
cap [m/s]: the highest surge it holds (its speed limit, WP_SPEED on ArduPilot Rover, or
its top speed, whichever is lower). Identified per boat (tools/identify_surge.py).

Why (docs/observers.md, "Without a water-speed sensor"): with the ground velocity as
the only speed measurement, the along-heading current and the surge enter every
measurement as their sum u_r + h' v_c; on a straight leg they cannot be told apart. The
command u_d is a second, independent input: through this model it predicts u_r, and
eq. (6) with u_r := u_hat makes the current observable on a straight leg. The
current estimate then converges to v_c + h (u_r - u_hat): it carries the model's own
error (a gain error of 1 % at 1.25 m/s is 0.0125 m/s of along-heading current).

Assumed: the response does not depend on the current (the boat's speed loop holds the
surge through the water; a loop on the speed over ground, as ArduPilot Rover's, makes
the along-heading current part of the "response": see docs/observers.md), no delay
beyond what T_u absorbs, a linear first-order loop below the cap, symmetric in
reverse.

Discretization: exact for the inputs held over a period dt (zero-order hold):
u_hat(t + dt) = w + (u_hat(t) - w) exp(-dt / T_u), w = sat(K u_d). What eq. (6a)
integrates over the period is the mean surge over it, (u_hat(t) + u_hat(t + dt)) / 2
(within (dt / T_u)^2 / 12 of the step from the exact mean: 8e-4 at dt = 0.1 s, T_u = 1 s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SurgeResponse:
    """T_u = time_constant_s [s] (> 0), K = gain (> 0), cap = cap_mps [m/s] (> 0)."""

    time_constant_s: float
    gain: float = 1.0
    cap_mps: float = math.inf

    def __post_init__(self):
        for name in ("time_constant_s", "gain", "cap_mps"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0.0
                    and not math.isnan(v)):
                raise ValueError(f"SurgeResponse.{name} = {v!r}: must be a number > 0")
        if math.isinf(self.time_constant_s) or math.isinf(self.gain):
            raise ValueError("SurgeResponse: time_constant_s and gain must be finite")


def surge_target(u_cmd: float, resp: SurgeResponse) -> float:
    """sat(K u_d): the surge the boat settles at under command u_cmd [m/s]."""
    w = resp.gain * u_cmd
    cap = resp.cap_mps
    return cap if w > cap else (-cap if w < -cap else w)


def surge_step(u_hat: float, u_cmd: float, resp: SurgeResponse,
               dt: float) -> tuple[float, float]:
    """Advance the model by dt [s] under the command u_cmd [m/s] held over it.
    Returns (u_hat at t + dt, the mean surge over the period) [m/s]."""
    w = surge_target(u_cmd, resp)
    nxt = w + (u_hat - w) * math.exp(-dt / resp.time_constant_s)
    return nxt, 0.5 * (u_hat + nxt)


def top_speed(X_u: float, X_uu: float, tau_u_max: float) -> float:
    """The surge at which the thrust limit tau_u_max [N] balances the damping
    -X_u u - X_|u|u u^2 (eq. 2a at rest): the highest surge a vehicle of that model
    holds [m/s]."""
    a, b = -X_uu, -X_u
    if a <= 0.0:
        return tau_u_max / b if b > 0.0 else math.inf
    return (-b + math.sqrt(b * b + 4.0 * a * tau_u_max)) / (2.0 * a)

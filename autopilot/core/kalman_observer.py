"""A Kalman state filter on the inputs of eq. (6): an alternative to the observer (6).

The paper's conclusion names state filters against sensor noise as the open
question; this is the linear one its model allows. Same inputs as eq. (6): the
measured position p = (x, y) [m, NED: x North, y East], heading psi [rad, from North
toward East], surge through the water u_r [m/s] and yaw rate r [rad/s]; same
outputs, as an ``ObserverState`` ``(x_hat, y_hat, v_cx_hat, v_cy_hat, v_r_hat)``.

Model, per control period dt [s] (state s = [x, y, v_cx, v_cy], current inertial):

    p_k+1  = p_k + dt w_k + dt v_c,k + n_p      w_k = sinc(a) R(psi_k + a) [u_r, v_hat_r]',
    v_c,k+1 = v_c,k + n_c                       a = r_k dt / 2                        (5)
    z_k    = p_k + m_k,   m_k ~ N(0, sigma_p^2 I)

i.e. eq. (5), p_dot = R v_r + v_c,xy, with the water-relative velocity a known input:
the displacement of a vehicle turning at the held rate r_k (the chord of the arc:
direction psi + r dt / 2, length sinc(r dt / 2) of the straight one), so a turn does
not show up as a current. The sway v_hat_r is eq. (6c), run open loop exactly as the
observer (6) runs it (sway is never measured and (6) does not correct it either).
F, B, H are constant; so are Q and R, hence P and the gain converge to the steady
state of the Riccati recursion whatever the data.

Tuning (``KalmanTuning``; autopilot/build.py derives it from the scenario):
- R = sigma_p^2 I with sigma_p the position noise (floor ``MIN_POSITION_NOISE_M``).
- Q per axis, [position, current]:
      [[(dt sigma_w)^2 + q dt^3/3, q dt^2/2], [q dt^2/2, q dt]]
  sigma_w [m/s]: 1-sigma error of the input w (surge and heading noise, the sway
  estimate's error, the inputs held over dt), white from tick to tick;
  q = sigma_c^2 [m^2/s^3]: the current's random walk (sigma_c in m/s per sqrt(s)),
  how fast the filter lets the current estimate move.
- P0 = diag(sigma_p^2, sigma_p^2, sigma_c0^2, sigma_c0^2): started at the first
  measured position with zero current, sigma_c0 [m/s] the prior on the current.

Guard: a non-finite position is not fed to the update (the prediction stands); a
non-finite heading, surge or yaw rate is replaced by the last finite one (the inputs
are held, as they are over a period), so one bad value never latches NaN into the
state. The autopilot process drops such measurements before the node already
(autopilot/plausibility.py); this guard is for the node used on its own.

numpy and filterpy (``filterpy.kalman.KalmanFilter``) do the matrix work: ``predict``
with the constant F, B, Q and the input w, ``update`` with the constant H and R (its
2 x 2 innovation covariance inverted in closed form). Per tick ~18 us against ~1.3 us
for eq. (6) in plain floats, 14-16x (docs/observers.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.core.observer import ObserverState, SwayModel, sway_rate

MIN_POSITION_NOISE_M = 1e-3   # R floor: a noiseless scenario still has float32 positions


@dataclass(frozen=True, slots=True)
class KalmanTuning:
    """sigma_p = position_noise_m [m], sigma_w = velocity_noise_mps [m/s],
    sigma_c = current_walk_mps_per_sqrt_s [m/s/sqrt(s)], sigma_c0 = current0_mps [m/s]."""

    position_noise_m: float
    velocity_noise_mps: float
    current_walk_mps_per_sqrt_s: float
    current0_mps: float

    def __post_init__(self):
        for name in ("position_noise_m", "velocity_noise_mps", "current_walk_mps_per_sqrt_s",
                     "current0_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"KalmanTuning.{name} = {v!r}: must be finite and >= 0")
        if self.current_walk_mps_per_sqrt_s == 0.0 and self.velocity_noise_mps == 0.0:
            raise ValueError("KalmanTuning: velocity_noise_mps and current_walk_mps_per_sqrt_s "
                             "cannot both be 0 (Q = 0: the filter would stop listening)")


def process_noise(tuning: KalmanTuning, dt: float) -> np.ndarray:
    """Q for the state [x, y, v_cx, v_cy] over dt [s] (see the module docstring)."""
    q = tuning.current_walk_mps_per_sqrt_s ** 2
    sw = tuning.velocity_noise_mps
    axis = np.array([[(dt * sw) ** 2 + q * dt ** 3 / 3.0, q * dt ** 2 / 2.0],
                     [q * dt ** 2 / 2.0, q * dt]])
    return np.kron(axis, np.eye(2))


def inverse_2x2(S: np.ndarray) -> np.ndarray:
    """S^-1 of the innovation covariance S = H P H' + R (2 x 2, positive definite as
    R is: det > 0)."""
    (a, b), (c, d) = S.tolist()
    det = a * d - b * c
    return np.array([[d / det, -b / det], [-c / det, a / det]])


class KalmanObserver:
    """One vehicle's filter. ``start`` on the first measurement, then per tick
    ``correct`` with the measured position at t_k (posterior at t_k) and ``predict``
    with the inputs at t_k (prior at t_k+1). Each returns the ObserverState."""

    def __init__(self, tuning: KalmanTuning, model: SwayModel, dt: float):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt = {dt!r}: must be a positive number of seconds")
        self.tuning, self.model, self.dt = tuning, model, dt
        # imported here: filterpy pulls in scipy (~50 MB, ~0.3 s), which a vehicle running
        # observer (6) never needs
        from filterpy.kalman import KalmanFilter
        kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
        eye2, zero2 = np.eye(2), np.zeros((2, 2))
        kf.F = np.block([[eye2, dt * eye2], [zero2, eye2]])
        kf.B = np.vstack([dt * eye2, zero2])                 # w [m/s] moves p only
        kf.H = np.hstack([eye2, zero2])
        sp = max(tuning.position_noise_m, MIN_POSITION_NOISE_M)
        kf.R = sp ** 2 * eye2
        kf.Q = process_noise(tuning, dt)
        kf.inv = inverse_2x2        # S is 2 x 2: closed form, ~5x faster than np.linalg.inv
        self.kf = kf
        self._P0 = np.diag([sp ** 2, sp ** 2, tuning.current0_mps ** 2, tuning.current0_mps ** 2])
        self._z = np.zeros((2, 1))
        self._u = np.zeros((2, 1))
        self.v_hat = 0.0
        self.inputs = (0.0, 0.0, 0.0)      # last finite (psi, u_r, r)
        self.rejected = 0                  # measurements or inputs not used (non-finite)
        self.est: ObserverState | None = None

    def start(self, x: float, y: float, current=(0.0, 0.0)) -> ObserverState:
        """At the first measured position, current ``current`` [m/s], zero sway."""
        self.kf.x = np.array([[x], [y], [current[0]], [current[1]]], dtype=float)
        self.kf.P = self._P0.copy()
        self.v_hat = 0.0
        return self._state()

    def correct(self, x: float, y: float) -> ObserverState:
        """Kalman update with the measured position z_k [m]; skipped if non-finite."""
        if math.isfinite(x) and math.isfinite(y):
            z = self._z
            z[0, 0], z[1, 0] = x, y
            self.kf.update(z)
        else:
            self.rejected += 1
        return self._state()

    def predict(self, psi: float, u_r: float, r: float) -> ObserverState:
        """Propagate over dt with the inputs at t_k held: model (5) and eq. (6c)."""
        if math.isfinite(psi) and math.isfinite(u_r) and math.isfinite(r):
            self.inputs = (psi, u_r, r)
        else:
            self.rejected += 1
            psi, u_r, r = self.inputs
        v_hat, dt = self.v_hat, self.dt
        a = 0.5 * r * dt
        k = 1.0 - a * a / 6.0 if abs(a) < 1e-4 else math.sin(a) / a   # chord / arc
        c, s = math.cos(psi + a), math.sin(psi + a)
        u = self._u
        u[0, 0] = k * (u_r * c - v_hat * s)     # R(psi + a) [u_r, v_hat]': North, East
        u[1, 0] = k * (u_r * s + v_hat * c)
        self.kf.predict(u=u)
        self.v_hat = v_hat + dt * sway_rate(v_hat, u_r, r, self.model)   # (6c), Euler
        return self._state()

    def _state(self) -> ObserverState:
        x, y, vcx, vcy = self.kf.x[:, 0].tolist()
        self.est = (x, y, vcx, vcy, self.v_hat)
        return self.est

    @property
    def covariance(self) -> np.ndarray:
        return self.kf.P

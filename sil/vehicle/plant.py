"""The plant node of one vehicle: the SIL stand-in for hull, thrusters, sensors and
the vehicle's own low-level autopilot (Sec. 6 inner loop). Wiring only: the math
is in ``sil.dynamics``.

Per plant step (default 50 Hz) the node samples its sensors (true state plus
seeded Gaussian noise on x, y, psi, u, r), runs the inner loop on that sample,
saturates, and integrates eqs. (1)-(2) by RK4 with the torques held. The
measurement handed to the autopilot at t_k is the sensor sample at t_k: it never
contains sway or current (Property 2). Ground truth is read through ``truth``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.signals import Measurement, Setpoint, measurement_of
from runtime.vehicle import VehicleParams
from sil.dynamics.inner_loop import InnerLoopGains, inner_loop_step
from sil.dynamics.model import State, rk4_step

_NOISE_BLOCK = 4096  # sensor-noise draws generated at once (same stream, fewer calls)


@dataclass(frozen=True)
class SensorNoise:
    """1-sigma noise of each sensed signal, SI units."""

    position_m: float
    heading_rad: float
    surge_mps: float
    yaw_rate_rps: float


class PlantNode:
    def __init__(self, vehicle_id: int, params: VehicleParams, gains: InnerLoopGains,
                 current: tuple[float, float], noise: SensorNoise, rng: np.random.Generator,
                 initial: State, dt_us: int, steps_per_tick: int):
        self.vehicle_id = vehicle_id
        self.params, self.gains, self.current = params, gains, tuple(current)
        self.noise, self.rng = noise, rng
        self.state: State = tuple(float(v) for v in initial)
        self.dt_us, self.dt = dt_us, dt_us * 1e-6
        self.steps_per_tick = steps_per_tick
        self.t_us = 0
        self.u_filt, self.r_filt = self.state[3], self.state[5]  # setpoint filters
        self.v_hat = 0.0                                         # eq. (6c), inner loop copy
        self.steps = self.saturated_steps = 0
        self.thrust = 0.0  # last surge force [N] (for a GCS's throttle display)
        self._draws: list = []
        self.sample = (0.0,) * 5
        self._resample()

    @property
    def truth(self) -> State:
        return self.state


    def measurement(self) -> Measurement:
        """The sensor sample now, stamped; built once per sample (the step, its flight
        controller and the links each read it every tick)."""
        m = self._measurement
        if m is None:
            m = self._measurement = measurement_of((self.t_us, *self.sample))
        return m

    def advance(self, setpoint: Setpoint, motors_on: bool = True) -> Measurement:
        """Hold ``setpoint`` for one control period; return the measurement at its end."""
        self._run(setpoint, motors_on, self.steps_per_tick)
        return self.measurement()

    def step(self, setpoint: Setpoint, motors_on: bool = True) -> None:
        """One plant step: sensors -> inner loop -> saturation -> RK4 over dt.

        Motors off (disarmed): no thrust or torque; the inner loop's filters and sway
        estimate still run, on the references it is given."""
        self._run(setpoint, motors_on, 1)

    def _run(self, setpoint: Setpoint, motors_on: bool, n: int) -> None:
        """``n`` plant steps (``step``) holding ``setpoint``, each ending with the
        sensors at its end (truth + seeded Gaussian noise, drawn in blocks). Written
        with the node's state in locals, stored back once (the simulator's hottest loop);
        the parameters, gains and noise are read once: they change only between ticks."""
        p, g, dt, current = self.params, self.gains, self.dt, self.current
        u_d, r_d = setpoint.surge_mps, setpoint.yaw_rate_rps
        noise = self.noise
        s_pos, s_psi, s_u, s_r = (noise.position_m, noise.heading_rad, noise.surge_mps,
                                  noise.yaw_rate_rps)
        state, sample, draws = self.state, self.sample, self._draws
        v_hat, u_filt, r_filt = self.v_hat, self.u_filt, self.r_filt
        tau_u, saturated = self.thrust, 0
        for _ in range(n):
            tau_u, tau_r, clipped, u_filt, r_filt, v_hat = inner_loop_step(
                p, g, sample[3], sample[4], v_hat, u_filt, r_filt, u_d, r_d, dt)
            if not motors_on:
                tau_u = tau_r = 0.0
            elif clipped:
                saturated += 1
            state = rk4_step(state, (tau_u, tau_r), current, p, dt)
            if not draws:
                draws = self._draws = self._noise_block()
            nx, ny, npsi, nu, nr = draws.pop()
            sample = (state[0] + s_pos * nx, state[1] + s_pos * ny, state[2] + s_psi * npsi,
                      state[3] + s_u * nu, state[5] + s_r * nr)
        self.state, self.sample, self.thrust = state, sample, tau_u
        self.v_hat, self.u_filt, self.r_filt = v_hat, u_filt, r_filt
        self.t_us += n * self.dt_us
        self.steps += n
        self.saturated_steps += saturated
        self._measurement = None   # built from the new sample when asked

    def _noise_block(self) -> list:
        """The next _NOISE_BLOCK draws of (x, y, psi, u, r) noise, to be taken by ``pop``."""
        return self.rng.standard_normal((_NOISE_BLOCK, 5)).tolist()[::-1]

    def _resample(self) -> None:
        """Sensors at the current time (at the start): truth + seeded Gaussian noise."""
        draws = self._draws
        if not draws:
            draws = self._draws = self._noise_block()
        nx, ny, npsi, nu, nr = draws.pop()
        n, state = self.noise, self.state
        self.sample = (state[0] + n.position_m * nx, state[1] + n.position_m * ny,
                       state[2] + n.heading_rad * npsi, state[3] + n.surge_mps * nu,
                       state[5] + n.yaw_rate_rps * nr)
        self._measurement = None   # built from this sample when asked

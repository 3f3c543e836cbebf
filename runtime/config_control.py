"""Scenario sections [outer_loop], [inner_loop], [observer] and [coordination]: the
autopilot's laws and their gains (docs/design.md section 8)."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from runtime.config_base import NonNeg, Pos, PosPair, Section
from runtime.config_params import declared_keys


class OuterLoopCfg(Section):
    strategy: Literal[1, 2] = 2
    delta_m: Annotated[float, Field(lt=0, ge=-100)] = -3.0
    k_x_mps: Pos = 0.3
    k_y_mps: Pos = 0.3
    k_z_per_s: Pos = 5.0


@declared_keys("inner_loop")
class InnerLoopCfg(Section):
    """Start values of INL_K_U, INL_K_R, INL_DFILT_S (sil/vehicle/firmware/parameters.py)."""


class ObserverCfg(Section):
    # "eq6": the paper's observer (6), gains below; "kalman": a Kalman filter on the same
    # inputs (autopilot/core/kalman_observer.py), R from noise.position_m, Q from
    # noise.surge_mps, noise.heading_deg at path.speed_mps and the kalman_* keys
    kind: Literal["eq6", "kalman"] = "eq6"
    k_p_per_s: PosPair = [1.0, 1.0]
    k_c_per_s2: PosPair = [0.2, 0.2]
    # 1 sigma of the water-relative velocity model's own error (sway estimate, inputs
    # held over a period), added in quadrature to the surge and heading noise [m/s]
    kalman_model_velocity_mps: Annotated[NonNeg, Field(le=10)] = 0.02
    # the current's random walk: how fast the estimate may move [m/s per sqrt(s)]
    kalman_current_walk_mps_per_sqrt_s: Annotated[Pos, Field(le=10)] = 0.002
    # prior 1 sigma of the current, started at zero [m/s]
    kalman_current0_mps: Annotated[Pos, Field(le=10)] = 0.5
    # the position the outer loop's error e uses: the measured one (the paper's laws)
    # or the observer's estimate (eq6: p_hat of (6a); kalman: the filtered position)
    control_position: Literal["measured", "estimate"] = "measured"
    # The observer's surge through the water (docs/observers.md, "Without a water-speed
    # sensor"): "measured", the vehicle's (our plant's ODOMETRY; a stock boat's as
    # ardupilot.water_speed says, which selects "model" for it by itself); "model", the
    # surge predicted from the node's own u_d by the boat's identified speed response
    # (autopilot/core/surge_model.py), for every vehicle: our plant then stands in for
    # a boat without a water-speed sensor, in any mode
    surge_input: Literal["measured", "model"] = "measured"
    # the speed response d u/dt = (sat(K u_d) - u) / T_u; a boat's own values, where
    # identified (tools/identify_surge.py), go in vehicles[].surge_response. T_u [s]: our
    # plant (Sirene-like model, default inner loop) identifies at 1.14 s; its mission
    # results are the same for 0.8-1.5 s (docs/observers.md)
    surge_time_constant_s: Annotated[float, Field(ge=0.01, le=60)] = 1.0
    # K: the boat's steady surge per commanded m/s (its error goes straight into the
    # current estimate: 1 % at 1.25 m/s is 0.0125 m/s)
    surge_gain: Annotated[float, Field(ge=0.5, le=2)] = 1.0
    # cap [m/s]: the highest surge the boat holds; absent: the vehicle model's top speed
    # (tau_u_max against its damping), and for a stock boat also WP_SPEED
    # (ardupilot.face_wp_speed_mps), whichever is lower
    surge_cap_mps: Annotated[float, Field(gt=0, le=20)] | None = None


class CoordinationCfg(Section):
    mode: Literal["continuous", "event", "periodic"] = "event"
    k_xi_per_s: Pos = 0.05
    epsilon2_m: Pos = 1.0
    # neighbour estimation blocks (autopilot/core/coordinator.py, docs/coordination-
    # estimators.md): one per link (the first four; the delay protocols need one of
    # them) or ``fleet``, eq. (14) over the whole fleet (every broadcast heard by all)
    estimator: Literal["anchor", "per_link", "degree", "nominal", "fleet"] = "anchor"
    periodic_rate_hz: Pos = 10.0
    # Sec. 4.3: none = update on receipt; handshake = "received" reply, both ends
    # update at t_k + 2 tau; tau_max = both update at t_k + tau_max if the reply came.
    delay_protocol: Literal["none", "handshake", "tau_max"] = "none"
    tau_max_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    handshake_timeout_s: Annotated[float, Field(gt=0, le=600)] = 10.0  # no reply: send again
    # guard time added to the replier's update time, so a reply up to this much slower
    # than its message still lets both ends update at the same instant
    handshake_margin_s: Annotated[float, Field(ge=0, le=600)] = 0.0

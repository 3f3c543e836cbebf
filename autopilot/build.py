"""Builds an autopilot's configuration from a validated scenario (start-up only)."""
from __future__ import annotations

import math

from autopilot.core.coordinator import CoordinationParams
from autopilot.core.kalman_observer import KalmanTuning
from autopilot.core.observer import ObserverGains, SwayModel
from autopilot.core.outer_loop import OuterLoopGains
from autopilot.core.paths import CompositePath, ConstantSpeed, LanePath
from autopilot.core.surge_model import SurgeResponse, top_speed
from autopilot.node import AutopilotConfig, AutopilotNode
from runtime.config import LoadedScenario, Scenario


def centre_path(scn: Scenario) -> CompositePath:
    return scn.path.centre()


def lanes(scn: Scenario) -> dict[int, LanePath]:
    centre = centre_path(scn)
    return {v.id: LanePath(centre, v.lane_offset_m) for v in scn.vehicles}


def control_period_us(scn: Scenario) -> int:
    return round(1e6 / scn.run.control_rate_hz)


def kalman_tuning(scn: Scenario) -> KalmanTuning | None:
    """The Kalman filter's noise levels from the scenario (None: observer (6)).

    sigma_p = noise.position_m; sigma_w^2 = noise.surge_mps^2 + (path.speed_mps *
    noise.heading)^2 + observer.kalman_model_velocity_mps^2 (surge noise along the
    heading, heading noise across it at the path speed, the model's own error)."""
    ob, n = scn.observer, scn.noise
    if ob.kind != "kalman":
        return None
    sigma_w = math.sqrt(n.surge_mps ** 2 + (scn.path.speed_mps * math.radians(n.heading_deg)) ** 2
                        + ob.kalman_model_velocity_mps ** 2)
    return KalmanTuning(n.position_m, sigma_w, ob.kalman_current_walk_mps_per_sqrt_s,
                        ob.kalman_current0_mps)


def surge_response(loaded: LoadedScenario, vehicle_id: int) -> SurgeResponse | None:
    """The speed response vehicle ``vehicle_id``'s observer predicts its surge with, or
    None: its measured surge (docs/observers.md, "Without a water-speed sensor").

    Used when observer.surge_input = "model" (every vehicle), or for a stock boat with
    ardupilot.water_speed = "model". Each value is the vehicle's own
    (vehicles[].surge_response) where given, else observer.surge_*'s; an absent cap is
    the vehicle model's top speed (its tau_u_max against its surge damping) and for a
    stock boat WP_SPEED (ardupilot.face_wp_speed_mps), whichever is lower."""
    scn = loaded.scenario
    vehicle = next(v for v in scn.vehicles if v.id == vehicle_id)
    stock = vehicle.profile == "ardupilot"
    ob = scn.observer
    if not (ob.surge_input == "model" or (stock and scn.ardupilot.water_speed == "model")):
        return None
    own = vehicle.surge_response

    def pick(name: str, default):
        mine = None if own is None else getattr(own, name)
        return mine if mine is not None else default

    cap = pick("cap_mps", ob.surge_cap_mps)
    if cap is None:
        model = loaded.models[vehicle_id]
        cap = top_speed(model.X_u, model.X_uu, model.tau_u_max)
        if stock:
            cap = min(cap, scn.ardupilot.face_wp_speed_mps)
    return SurgeResponse(pick("time_constant_s", ob.surge_time_constant_s),
                         pick("gain", ob.surge_gain), cap)


def autopilot_config(loaded: LoadedScenario, vehicle_id: int) -> AutopilotConfig:
    scn = loaded.scenario
    vehicle = next(v for v in scn.vehicles if v.id == vehicle_id)
    o, c, ob = scn.outer_loop, scn.coordination, scn.observer
    return AutopilotConfig(
        vehicle_id=vehicle_id,
        lane=LanePath(centre_path(scn), vehicle.lane_offset_m),
        speed_profile=ConstantSpeed(scn.path.speed_mps),
        strategy=o.strategy,
        outer=OuterLoopGains(o.delta_m, o.k_x_mps, o.k_y_mps, o.k_z_per_s),
        observer=ObserverGains(ob.k_p_per_s[0], ob.k_p_per_s[1], ob.k_c_per_s2[0],
                               ob.k_c_per_s2[1]),
        sway_model=SwayModel.from_vehicle(loaded.models[vehicle_id]),
        coordination=CoordinationParams(
            c.mode, c.k_xi_per_s, c.epsilon2_m, c.estimator,
            round(scn.run.control_rate_hz / c.periodic_rate_hz), c.delay_protocol,
            c.tau_max_s, c.handshake_timeout_s, 1.0 / scn.run.control_rate_hz,
            c.handshake_margin_s),
        neighbours_of=scn.neighbours_of(),
        gamma0={v.id: v.initial.gamma_m for v in scn.vehicles},
        dt_us=control_period_us(scn),
        kalman=kalman_tuning(scn),
        control_position=ob.control_position,
        surge_response=surge_response(loaded, vehicle_id),
    )


def autopilot_node(loaded: LoadedScenario, vehicle_id: int) -> AutopilotNode:
    return AutopilotNode(autopilot_config(loaded, vehicle_id))

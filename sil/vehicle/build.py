"""Builds a plant node from a validated scenario (start-up only). Imports no autopilot code."""
from __future__ import annotations

import math

import numpy as np

from runtime.config import LoadedScenario
from runtime.vehicle import model_value
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.firmware.parameters import PARAMETERS
from sil.vehicle.firmware.params import ParamTable
from sil.vehicle.firmware.station_keeping import HOLDS_POSITION
from sil.vehicle.flight_controller import FlightController, param_specs
from sil.vehicle.plant import PlantNode, SensorNoise

# Independent random streams: (scenario seed, stream kind, vehicle or link id).
STREAM_SENSOR_NOISE = 1


def rng_for(seed: int, kind: int, ident: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, kind, ident]))


def plant_node(loaded: LoadedScenario, vehicle_id: int) -> PlantNode:
    scn = loaded.scenario
    v = next(v for v in scn.vehicles if v.id == vehicle_id)
    i, n = v.initial, scn.noise
    dt_us = round(1e6 / scn.run.plant_rate_hz)
    return PlantNode(
        vehicle_id=vehicle_id,
        params=loaded.models[vehicle_id],
        gains=InnerLoopGains(scn.inner_loop.k_u_N_s_per_m, scn.inner_loop.k_r_N_m_s,
                             scn.inner_loop.derivative_filter_s),
        current=tuple(scn.environment.current_mps),
        noise=SensorNoise(n.position_m, math.radians(n.heading_deg), n.surge_mps,
                          math.radians(n.yaw_rate_dps)),
        rng=rng_for(scn.run.seed, STREAM_SENSOR_NOISE, vehicle_id),
        initial=(i.x_m, i.y_m, math.radians(i.heading_deg), i.surge_mps, i.sway_mps,
                 math.radians(i.yaw_rate_dps)),
        dt_us=dt_us,
        steps_per_tick=round(scn.run.plant_rate_hz / scn.run.control_rate_hz),
    )


def start_values(loaded: LoadedScenario, vehicle_id: int) -> dict[str, float | str]:
    """Each declared parameter's start value (sil/vehicle/firmware/parameters.py) that
    the scenario gives: its key's ("vehicles.id": this vehicle's entry), or its vehicle
    file key's. The others start at their declared defaults."""
    scn = loaded.scenario
    vehicle = next(v for v in scn.vehicles if v.id == vehicle_id)
    out: dict[str, float | str] = {}
    for p in PARAMETERS:
        if p.key:
            section, _, field = p.key.partition(".")
            held = vehicle if section == "vehicles" else getattr(scn, section)
            out[p.name] = getattr(held, field)
        elif p.model_key:
            out[p.name] = model_value(loaded.models[vehicle_id], p.model_key)
    return out


def flight_controller(loaded: LoadedScenario, vehicle_id: int) -> FlightController:
    """The vehicle's flight controller; HOLD holds position where the vehicle type's
    stock firmware does (a submarine: ArduSub's POSHOLD; an ArduPilot-profile vehicle is
    a Rover boat, whose HOLD does not)."""
    scn = loaded.scenario
    profile = next(v for v in scn.vehicles if v.id == vehicle_id).profile
    holds = HOLDS_POSITION[scn.mavlink.vehicle_type] and profile == "sil"
    return FlightController(ParamTable(param_specs(profile, start_values(loaded, vehicle_id))),
                            holds_position=holds)

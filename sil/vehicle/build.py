"""Builds a plant node from a validated scenario (start-up only). Imports no autopilot code."""
from __future__ import annotations

import math

import numpy as np

from runtime.config import LoadedScenario
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.firmware.params import ParamTable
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


# ground-station stream rates at start [Hz] (parameters TEL_*_HZ change them)
GCS_TELEMETRY_HZ = {"TEL_HB_HZ": 1.0, "TEL_SYS_HZ": 1.0, "TEL_GPS_HZ": 2.0, "TEL_GPOS_HZ": 2.0,
                    "TEL_LPOS_HZ": 2.0, "TEL_ATT_HZ": 4.0, "TEL_VFR_HZ": 2.0, "TEL_HOME_HZ": 0.2}


def flight_controller(loaded: LoadedScenario, vehicle_id: int) -> FlightController:
    scn = loaded.scenario
    p = loaded.models[vehicle_id]
    il = scn.inner_loop
    gains = InnerLoopGains(il.k_u_N_s_per_m, il.k_r_N_m_s, il.derivative_filter_s)
    stock = next(v for v in scn.vehicles if v.id == vehicle_id).profile == "ardupilot"
    return FlightController(ParamTable(param_specs(
        vehicle_id, gains, p.tau_u_max, p.tau_r_max, scn.firmware, GCS_TELEMETRY_HZ,
        scn.ardupilot.face_wp_speed_mps if stock else None)))

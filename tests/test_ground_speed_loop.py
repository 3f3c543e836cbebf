"""The SIL ArduPilot face's speed loop (sil/vehicle/faces/ardupilot.py): "water" holds the
surge through the water, "ground" the speed over ground along the heading, as Rover's
loop does. In process: one vehicle of the paper scenario (heading 45 deg into a current
of (0.2, 0.1) m/s North, East), a constant GUIDED target, the plant's true state read."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import PAPER
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.signals import Setpoint
from sil.vehicle.build import flight_controller, plant_node
from sil.vehicle.faces.ardupilot import ArdupilotFace
from sil.vehicle.firmware.state import Mode
from sil.vehicle.step import VehicleStep

SCENARIO = PAPER / "strategy2-event.toml"
STOCK = ["mavlink.vehicle_type=surface_boat", "vehicles.0.profile=ardupilot"]
U_D = 1.0          # the GUIDED speed target [m/s]
RUN_S, TAIL_S = 40.0, 15.0


def _vehicle(loop: str):
    loaded = load_scenario(SCENARIO, STOCK + [f"ardupilot.face_speed_loop={loop}"])
    dt_us = round(1e6 / loaded.scenario.run.control_rate_hz)
    plant, fc = plant_node(loaded, 1), flight_controller(loaded, 1)
    fc.start_guided(0.0)
    face = ArdupilotFace(loaded.scenario.ardupilot, lambda: 1e3)   # long booted
    return plant, fc, face, VehicleStep(plant, fc, face, dt_us), dt_us


def _steady(loop: str) -> tuple[float, float, float]:
    """Over the last TAIL_S of RUN_S with target (U_D, 0): the mean surge through the
    water, the mean speed over ground along the heading, and h'v_c [m/s]."""
    plant, fc, _, step, dt_us = _vehicle(loop)
    n = round(RUN_S * 1e6 / dt_us)
    tail = n - round(TAIL_S * 1e6 / dt_us)
    surge, along = [], []
    for k in range(n):
        x0, y0 = plant.truth[:2]
        step.control_tick(Setpoint(plant.t_us, U_D, 0.0))
        if k >= tail:
            x1, y1 = plant.truth[:2]
            psi = plant.state[2]
            h = (math.cos(psi), math.sin(psi))   # heading in the NED frame
            along.append((h[0] * (x1 - x0) + h[1] * (y1 - y0)) / (dt_us * 1e-6))
            surge.append(plant.state[3])
    psi, (c_n, c_e) = plant.state[2], plant.current
    return float(np.mean(surge)), float(np.mean(along)), math.cos(psi) * c_n + math.sin(psi) * c_e


def test_the_water_loop_holds_the_surge_and_the_current_adds_to_the_ground_speed():
    surge, along, h_c = _steady("water")
    assert h_c > 0.1                       # the current has a real part along the heading
    assert surge == pytest.approx(U_D, abs=0.03)
    assert along == pytest.approx(U_D + h_c, abs=0.03)


def test_the_ground_loop_holds_the_speed_over_ground_along_the_heading_as_rover_does():
    surge, along, h_c = _steady("ground")
    assert h_c > 0.1
    assert along == pytest.approx(U_D, abs=0.03)          # what Rover's loop holds
    assert surge == pytest.approx(U_D - h_c, abs=0.03)    # the water speed it takes


def test_the_ground_loop_changes_only_a_guided_speed():
    plant, fc, face, _, _ = _vehicle("ground")
    psi, (c_n, c_e) = plant.state[2], plant.current
    h_c = math.cos(psi) * c_n + math.sin(psi) * c_e
    assert face.references(1.2, 0.05, plant, fc) == pytest.approx((1.2 - h_c, 0.05))
    fc.state.set_mode(Mode.HOLD, 1.0)   # HOLD's references are its own, not a speed target
    assert face.references(0.3, 0.0, plant, fc) == (0.3, 0.0)
    fc.state.set_mode(Mode.GUIDED, 2.0)
    face.stopped = True                 # Rover's 3 s timeout: stopped, whatever the loop
    assert face.references(1.2, 0.05, plant, fc) == (0.0, 0.0)


@pytest.mark.parametrize("value", ["air", "GROUND", "", "1", "[1]"])
def test_a_speed_loop_that_is_not_one_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError) as exc:
        load_scenario(SCENARIO, STOCK + [f"ardupilot.face_speed_loop={value}"])
    text = str(exc.value)
    assert "face_speed_loop" in text and "water" in text and "ground" in text, text

"""Stock boats without a water-speed sensor, on the wall clock: three plants presenting
ArduPilot Rover's face (sil/vehicle/faces/ardupilot.py), their autopilots on the surge
model (ardupilot.water_speed = "model", the default: docs/observers.md, "Without a
water-speed sensor"), the paper's mission with its current. Boot delays shortened as in
tests/test_ardupilot_profile.py; every wait bounded (the run's own duration and the
harness's timeouts)."""
from __future__ import annotations

import json
import tomllib

from conftest import PAPER, run_paper
from cpf.cli import main
from test_ardupilot_profile import STOCK

SCENARIO = str(PAPER / "strategy2-event.toml")


def test_stock_boats_find_the_current_without_water_speed(tmp_path):
    """50 s of mission: the current within 0.05 m/s at the end (0.15-0.2 m/s with the
    ground-velocity estimate at this time, 0.016 with our plant's measured surge), the
    broadcasts within 1.5 x those of our plant in process."""
    out = tmp_path / "stock"
    assert main(["run", SCENARIO, "--mode", "realtime", "--out", str(out), "--port-base", "auto",
                 "--duration", "50", "--seed", "1", "--quiet", "--no-plots", *STOCK]) == 0
    stock = json.loads((out / "metrics.json").read_text())
    resolved = tomllib.loads((out / "scenario.resolved.toml").read_text())
    assert resolved["ardupilot"]["water_speed"] == "model"
    assert stock["status"] == "completed" and stock["sim_time_s"] >= 45.0
    assert stock["current_error_final_mps"] < 0.05
    ours, _ = run_paper("strategy2-event", 1, "run.duration_s=50")
    assert stock["broadcasts_total"] <= 1.5 * ours["broadcasts_total"]
    for i in (1, 2, 3):
        assert "ArduPilot boat armed, GUIDED" in (out / "logs" / f"autopilot-{i}.log").read_text()

"""The CPF autopilot drives stock ArduPilot Rover boats (profile "ardupilot").

Three plants present ArduPilot Rover's face (sil/vehicle/faces/ardupilot.py: arming and GUIDED
refused while they boot, no ODOMETRY, state streams on their own boot clock, an EKF
origin of their own, Rover's 3 s GUIDED timeout); three autopilots in that profile and
the router, in real time. Boot delays are shortened (2 s / 4 s instead of 25 s / 45 s)
to keep CI short; every wait is bounded.
"""
from __future__ import annotations

import json
import tomllib
import os
import signal
import subprocess
import sys
import time

from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.ports import free_port_base
from test_vehicle_gcs import GUIDED, HOLD, Gcs, _is, mav

STOCK = ["--set", "mavlink.vehicle_type=surface_boat", "--set", "ardupilot.face_arm_after_s=2",
         "--set", "ardupilot.face_guided_after_s=4"] + [
    a for i in range(3) for a in ("--set", f"vehicles.{i}.profile=ardupilot")]
SCENARIO = str(PAPER / "strategy2-event.toml")


def test_stock_boats_follow_the_mission_as_well_as_our_plant(tmp_path):
    """>= 60 s of mission after arming and GUIDED, errors within stated bounds of the
    same scenario and seed in our own profile (in-process = lockstep)."""
    common = ["--duration", "70", "--seed", "1", "--quiet", "--no-plots"]
    assert main(["run", SCENARIO, "--mode", "realtime", "--out", str(tmp_path / "stock"),
                 "--port-base", "auto", *common, *STOCK]) == 0
    assert main(["run", SCENARIO, "--mode", "inprocess", "--out", str(tmp_path / "sil"),
                 *common]) == 0
    stock = json.loads((tmp_path / "stock" / "metrics.json").read_text())
    sil = json.loads((tmp_path / "sil" / "metrics.json").read_text())
    assert stock["sim_time_s"] >= 60.0
    # bounds: path following within 0.5 m, formation within 1 m of our profile's run
    assert stock["pf_error_final_m"] < sil["pf_error_final_m"] + 0.5
    assert stock["formation_error_final_m"] < sil["formation_error_final_m"] + 1.0
    # without a water-speed sensor, on the surge model (ardupilot.water_speed = "model",
    # the default; docs/observers.md "Without a water-speed sensor"): the current within
    # 0.05 m/s (0.15-0.2 with the ground-velocity estimate, 0.016 with our plant's
    # measured surge), the broadcasts within 1.5 x those of our plant
    resolved = tomllib.loads((tmp_path / "stock" / "scenario.resolved.toml").read_text())
    assert resolved["ardupilot"]["water_speed"] == "model"
    assert stock["current_error_final_mps"] < 0.05
    assert 0 < stock["broadcasts_total"] <= 1.5 * sil["broadcasts_total"]
    logs = {i: (tmp_path / "stock" / "logs" / f"autopilot-{i}.log").read_text() for i in (1, 2, 3)}
    for log in logs.values():
        assert "Arm: System not initialised" in log and "Flight mode change failed" in log
        assert "ArduPilot boat armed, GUIDED" in log
        assert "WP_SPEED" not in log        # Rover's 2 m/s covers the outer lane's 1.67 m/s
        assert "mission ended: HOLD" in log  # [ardupilot] end_mode: the operator takes over


def _pids(partial) -> dict:
    deadline = time.monotonic() + 60
    while not (partial / "ready").exists() or len(list((partial / "ready").iterdir())) < 7:
        assert time.monotonic() < deadline, "processes not ready in 60 s"
        time.sleep(0.05)
    return {p.name: int(p.read_text()) for p in (partial / "ready").iterdir()}


def test_operator_handover_and_stale_state(tmp_path):
    """Vehicle 2 is switched to HOLD from a GCS and back: its autopilot stops commanding
    and resumes; vehicle 3's flight controller freezes for 2 s (SIGSTOP): its autopilot
    stops on stale state and recovers; the others carry on and the run completes."""
    gcs = Gcs()
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "run", SCENARIO, "--mode", "realtime",
         "--duration", "35", "--out", str(out), "--quiet", "--no-plots",
         "--port-base", str(free_port_base([1, 2, 3])),
         "--set", f"endpoints.gcs=udp:127.0.0.1:{gcs.port}", *STOCK,
         "--set", "ardupilot.face_wp_speed_mps=1.5", "--set", "ardupilot.end_mode=LOITER"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pids = _pids(out)
        for vid in (1, 2, 3):
            gcs.recv(lambda m, v=vid: _is("HEARTBEAT", v)(m) and m.custom_mode == GUIDED, 60)
        gcs.recv(lambda m: _is("VFR_HUD", 2)(m) and m.airspeed > 0.5, 30)
        gcs.send(2, gcs.mav.command_long_encode(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0))
        assert gcs.ack(2, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
        gcs.recv(lambda m: _is("VFR_HUD", 2)(m) and m.airspeed < 0.1, 20)   # held: stopped
        os.kill(pids["plant-3"], signal.SIGSTOP)                             # vehicle 3 freezes
        time.sleep(2.0)
        os.kill(pids["plant-3"], signal.SIGCONT)
        gcs.send(2, gcs.mav.command_long_encode(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0))
        assert gcs.ack(2, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
        gcs.recv(lambda m: _is("VFR_HUD", 2)(m) and m.airspeed > 0.5, 20)   # commanded again
        moving = gcs.recv(lambda m: _is("VFR_HUD", 1)(m), 5)                # vehicle 1 never stopped
        assert moving.airspeed > 0.5
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30)
        gcs.sock.close()
    log2 = (out / "logs" / "autopilot-2.log").read_text()
    assert "stopped commanding: vehicle not in GUIDED (operator)" in log2
    assert log2.index("stopped commanding: vehicle not in GUIDED") < log2.rindex("commanding again")
    log3 = (out / "logs" / "autopilot-3.log").read_text()
    assert "stopped commanding: LOCAL_POSITION_NED" in log3 or "stopped commanding: ATTITUDE" in log3
    assert log3.rindex("stopped commanding") < log3.rindex("commanding again")
    log1 = (out / "logs" / "autopilot-1.log").read_text()
    assert log1.count("stopped commanding") == 0
    # the end mode asked for is not in the SIL face's firmware: refused, then HOLD
    assert "end mode LOITER refused" in log1 and "mission ended: HOLD" in log1
    assert "warning: WP_SPEED = 1.5 m/s caps the speed; the outer lane needs 1.67 m/s" in log1

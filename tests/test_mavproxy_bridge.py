"""MAVProxy as the bridge between a stock boat and its companion computer (as on a real
boat: docs/stock-boats.md "The bridge"), in front of our plant's ArduPilot face.

Vehicle 1's MAVLink goes plant <-> MAVProxy <-> autopilot; vehicles 2 and 3 are direct.
With MAVProxy's default ``--streamrate 4`` the bridge asks the vehicle for its own
rates and wins: the autopilot sees its state at 4 Hz instead of the 10 Hz it asked for,
and says so (log and STATUSTEXT). One real-time run of 30 s.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import PAPER, ROOT
from runtime.ports import free_port_base

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
pytestmark = pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                                reason="MAVProxy is not installed (pip install -e .[test])")
SCENARIO = str(PAPER / "strategy2-event.toml")
STOCK = ["--set", "mavlink.vehicle_type=surface_boat", "--set", "ardupilot.face_arm_after_s=2",
         "--set", "ardupilot.face_guided_after_s=3", "--set", "run.duration_s=30"] + [
    a for i in range(3) for a in ("--set", f"vehicles.{i}.profile=ardupilot")]


def _bridged_run(tmp_path: Path, streamrate: str) -> dict[str, str]:
    fleet_base = free_port_base([1, 2, 3])
    plant_base = free_port_base([1])                 # plant 1 alone, behind the bridge
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    common = ["--scenario", SCENARIO, "--mode", "realtime", "--run-dir", str(run_dir),
              "--set", "zenoh.auth=off", *STOCK]
    fleet = ["--set", f"endpoints.base_port={fleet_base}"]
    nodes = {"router": ["router", *fleet], "plant-1": ["plant", "--vehicle", "1",
                                                       "--set", f"endpoints.base_port={plant_base}"]}
    for i in (2, 3):
        nodes[f"plant-{i}"] = ["plant", "--vehicle", str(i), *fleet]
    for i in (1, 2, 3):
        nodes[f"autopilot-{i}"] = ["autopilot", "--vehicle", str(i), *fleet]
    env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(tmp_path))
    procs = {}
    try:
        # the plant sends to its companion at plant_base + 11: the bridge's master end;
        # the autopilot sends to its vehicle at fleet_base + 10: the bridge's out end
        procs["mavproxy"] = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{plant_base + 11}",
             f"--out=udpin:127.0.0.1:{fleet_base + 10}", f"--streamrate={streamrate}",
             f"--state-basedir={tmp_path}", "--daemon", "--default-modules=link"],
            env=env, cwd=tmp_path, stdin=subprocess.DEVNULL,
            stdout=open(tmp_path / "mavproxy.log", "w"), stderr=subprocess.STDOUT)
        for name, argv in nodes.items():
            procs[name] = subprocess.Popen([sys.executable, "-m", "cpf.cli", *argv, *common],
                                           cwd=ROOT, stdout=open(run_dir / f"{name}.log", "w"),
                                           stderr=subprocess.STDOUT)
        codes = {n: procs[n].wait(timeout=120) for n in nodes}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
    logs = {n: (run_dir / f"{n}.log").read_text() for n in nodes}
    assert codes == {n: 0 for n in nodes}, logs
    return logs


def test_a_bridge_that_sets_its_own_rate_is_noticed(tmp_path):
    """MAVProxy's default --streamrate 4: vehicle 1's state comes at 4 Hz and its autopilot
    says so; vehicles 2 and 3, direct, get what they asked for and say nothing. (With
    --streamrate=-1 the bridge asks nothing and no warning comes: checked by hand, 30 s.)"""
    logs = _bridged_run(tmp_path, "4")
    bridged = logs["autopilot-1"]
    assert "ArduPilot boat armed, GUIDED" in bridged and "mission ended: HOLD" in bridged
    assert "LOCAL_POSITION_NED arrives at" in bridged, bridged
    for i in (2, 3):   # direct links: the rate asked for
        assert "arrives at" not in logs[f"autopilot-{i}"]

"""Real time, nodes started by hand as in the field: one mission time for the fleet, an
autopilot killed mid-run and started again takes its vehicle back and rejoins, and a
router killed and started again takes the mission up.

Two runs of about 40 s of wall time each: (1) autopilot 3 comes up 3 s after the others
(the router waits for it: tick 0 is one instant for all), autopilot 2 is SIGKILLed at
mission time ~8 s and started again ~4 s later; (2) the router is SIGKILLed at ~8 s and
started again ~4 s later, and vehicle 3's plant (its flight controller) is SIGKILLed at
~16 s and started again 2 s later.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER, ROOT
from runtime.ports import free_port_base

SCENARIO = PAPER / "strategy2-event.toml"
DURATION_S = 30.0
DT_S = 0.1


def _epoch(run_dir: Path, timeout_s: float = 60.0) -> float:
    """The mission epoch, from the router's log line's first appearance (wall clock)."""
    deadline = time.monotonic() + timeout_s
    log = run_dir / "router.log"
    while time.monotonic() < deadline:
        if log.exists() and "mission time 0" in log.read_text():
            return time.time()
        time.sleep(0.05)
    raise AssertionError(f"no mission start in {timeout_s} s: {log.read_text() if log.exists() else ''}")


class Fleet:
    """Standalone nodes of one real-time run in ``run_dir``, each logging to <name>.log."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        base = free_port_base([1, 2, 3])
        self.common = ["--scenario", str(SCENARIO), "--run-dir", str(run_dir), "--mode",
                       "realtime", "--set", f"endpoints.base_port={base}",
                       "--set", f"run.duration_s={DURATION_S}", "--set", "run.vehicle_timeout_s=3"]
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *argv: str) -> None:
        with open(self.run_dir / f"{name}.log", "w") as log:
            self.procs[name] = subprocess.Popen([sys.executable, "-m", "cpf.cli", *argv,
                                                 *self.common], cwd=ROOT, stdout=log,
                                                stderr=subprocess.STDOUT)

    def kill(self, name: str) -> int:
        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGKILL)
        return proc.wait(timeout=10)

    def wait(self) -> dict[str, int]:
        return {name: p.wait(timeout=DURATION_S + 60) for name, p in self.procs.items()}

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)


@pytest.fixture(scope="module")
def rejoin_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("rejoin")
    fleet = Fleet(run_dir)
    start = fleet.start
    try:
        start("router", "router")
        for i in (1, 2, 3):
            start(f"plant-{i}", "plant", "--vehicle", str(i))
        for i in (1, 2):
            start(f"autopilot-{i}", "autopilot", "--vehicle", str(i))
        time.sleep(3.0)
        start("autopilot-3", "autopilot", "--vehicle", "3")    # late: the fleet waits for it
        t_start = _epoch(run_dir)
        time.sleep(max(0.0, t_start + 8.0 - time.time()))
        assert fleet.kill("autopilot-2") == -signal.SIGKILL
        time.sleep(4.0)
        start("autopilot-2b", "autopilot", "--vehicle", "2")
        codes = fleet.wait()
    finally:
        fleet.stop()
    return run_dir, codes


@pytest.fixture(scope="module")
def router_restart_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("router-restart")
    fleet = Fleet(run_dir)
    try:
        fleet.start("router", "router")
        for i in (1, 2, 3):
            fleet.start(f"plant-{i}", "plant", "--vehicle", str(i))
            fleet.start(f"autopilot-{i}", "autopilot", "--vehicle", str(i))
        t_start = _epoch(run_dir)
        time.sleep(max(0.0, t_start + 8.0 - time.time()))
        assert fleet.kill("router") == -signal.SIGKILL
        time.sleep(4.0)
        fleet.start("router-b", "router")
        time.sleep(max(0.0, t_start + 16.0 - time.time()))
        assert fleet.kill("plant-3") == -signal.SIGKILL     # vehicle 3's flight controller
        time.sleep(2.0)
        fleet.start("plant-3b", "plant", "--vehicle", "3")  # reboots
        codes = fleet.wait()
    finally:
        fleet.stop()
    return run_dir, codes


def _rows(run_dir: Path, name: str) -> np.ndarray:
    stats = json.loads((run_dir / "raw" / f"{name}.json").read_text())
    width = stats["rows"]["width"]
    return np.fromfile(run_dir / "raw" / f"{name}.f64", dtype="<f8").reshape(-1, width)


def test_every_node_ends_well(rejoin_run):
    run_dir, codes = rejoin_run
    logs = {n: (run_dir / f"{n}.log").read_text() for n in codes}
    assert codes == {n: 0 for n in codes}, logs


def test_one_tick_zero_for_the_fleet_though_a_vehicle_came_up_late(rejoin_run):
    """Vehicle 3's autopilot started 3 s after the others; with zero channel delay the
    copies reach the router within a tick of the time tag they carry (a message stamped
    t_k+1 is sent during tick k), for every sender: the clocks agree to a tick. None is
    early; nine in ten are on time, and none is a second late (clocks a second apart, as
    before the mission time, put every copy of a sender 1-3 s off). On a loaded machine
    one copy may cross the transport late (seen once: 0.81 s, the sender's loop on time)."""
    run_dir, _ = rejoin_run
    records = [json.loads(line) for line in (run_dir / "router.jsonl").read_text().splitlines()]
    by_sender = {}
    for r in records:
        if r["fate"] == "delivered":
            by_sender.setdefault(r["src"], []).append(r["t_deliver"] - r["t_send"])
    assert sorted(by_sender) == [1, 2, 3]
    for src, lags in by_sender.items():
        lags.sort()
        assert -DT_S - 0.06 < lags[0] and lags[int(0.9 * (len(lags) - 1))] < 0.06 \
            and lags[-1] < 1.0, (src, lags)
    for i in (1, 3):
        mission = json.loads((run_dir / "raw" / f"autopilot-{i}.json").read_text())["clock"]["mission"]
        assert mission["epoch_unix_s"] > 1.7e9 and abs(mission["offset_min_ms"]) < 50.0


def test_a_restarted_autopilot_takes_its_vehicle_back_and_rejoins(rejoin_run):
    run_dir, _ = rejoin_run
    router = json.loads((run_dir / "raw" / "router.json").read_text())
    events = [(e["vehicle"], e["event"]) for e in router["lost_vehicles"]]
    assert (2, "restarted") in events
    assert {v for v, _ in events} == {2}, events           # 1 and 3 were never lost
    assert router["end"]["reason"] == "duration" and router["end"]["last_tick"] == 299

    plant = json.loads((run_dir / "raw" / "plant-2.json").read_text())
    kinds = [(e["kind"], e["t_s"]) for e in plant["events"]]
    held = [t for k, t in kinds if k == "failsafe"]
    cleared = [t for k, t in kinds if k == "failsafe_cleared"]
    assert held and cleared and cleared[-1] > held[0]       # held while alone, then back
    assert not [t for t in held if t > cleared[-1]], kinds  # and not held again
    assert plant["setpoint_drops"] == {}

    log = (run_dir / "autopilot-2b.log").read_text()
    assert "joining at tick" in log and "joined at t =" in log
    rows = _rows(run_dir, "autopilot-2")
    ticks = rows[:, 0]
    restart_tick = next(t for t in ticks if t >= 100)   # rows of the second instance
    assert restart_tick >= 110 and ticks[-1] == 299     # it ran to the end of the mission
    # coordinating again (eq. 15 on each other's gamma): over the last 5 s vehicle 2,
    # behind, hurries (v_tilde_d > 0) and its neighbour 1 waits for it (v_tilde_d < 0)
    one = _rows(run_dir, "autopilot-1")
    last_5s = lambda r: r[r[:, 0] >= 250]   # noqa: E731
    assert (last_5s(rows)[:, 3] > 0.2).all() and (last_5s(one)[:, 3] < 0.0).all()
    assert last_5s(one)[-1, 1] > last_5s(rows)[-1, 1]
    for i in (1, 3):   # its messages were taken: numbered on from the fleet's count
        stats = json.loads((run_dir / "raw" / f"autopilot-{i}.json").read_text())
        assert "duplicate" not in stats["inbox_dropped"], stats["inbox_dropped"]
        assert "gamma_jump" not in stats["inbox_dropped"], stats["inbox_dropped"]


def test_a_router_started_again_takes_the_mission_up(router_restart_run):
    """The boats notice the silence (log and STATUSTEXT to the vehicle, which a GCS gets),
    go on on their estimates, reconnect to the new router, which takes up the mission
    time from their READYs; the run ends at its planned tick."""
    run_dir, codes = router_restart_run
    logs = {n: (run_dir / f"{n}.log").read_text() for n in codes}
    assert codes == {n: 0 for n in codes}, logs
    assert "taking up the mission under way" in logs["router-b"]
    router = json.loads((run_dir / "raw" / "router.json").read_text())
    assert router["end"]["reason"] == "duration" and router["end"]["last_tick"] == 299
    assert router["mission"]["taken_up_from_the_vehicles"] is True
    for i in (1, 2, 3):
        assert "router silent" in logs[f"autopilot-{i}"] and "router heard again" in logs[f"autopilot-{i}"]
        stats = json.loads((run_dir / "raw" / f"autopilot-{i}.json").read_text())
        (start, end), = stats["clock"]["mission"]["router_silences_s"]
        assert 6.0 < start < 10.0 and start + 3.0 < end < start + 10.0, (start, end)
        rows = _rows(run_dir, f"autopilot-{i}")
        assert rows[-1, 0] == 299 and np.all(np.diff(rows[:, 0]) >= 1)   # it kept ticking
    from pymavlink import mavutil
    tlog = mavutil.mavlink_connection(str(run_dir / "mavlink" / "fc-1.tlog"))
    texts = []
    while (m := tlog.recv_match(type="STATUSTEXT")) is not None:
        texts.append(m.text)
    assert any("CPF router silent" in t for t in texts) and "CPF router heard again" in texts


def test_the_restarted_vehicle_is_continuous_in_the_collected_run(rejoin_run, tmp_path):
    """cpf collect of the run directory: vehicle 2's rows go on after the gap its restart
    left, and the gap is named (not filled)."""
    import csv

    from cpf.cli import main
    run_dir, _ = rejoin_run
    out = tmp_path / "collected"
    assert main(["collect", str(run_dir), "--scenario", str(SCENARIO), "--out", str(out),
                 "--no-plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"].startswith("partial") and "autopilot-2" in metrics["status"]
    with open(out / "timeseries.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["vehicle"] == "2"]
    t = np.array([float(r["t_s"]) for r in rows])
    assert t[0] < 1.0 and t[-1] > DURATION_S - 0.5      # from the start to the end
    gaps = np.diff(t)
    # the restart's gap, once: the 4 s the test waits, and the new process's start-up
    # (imports, its session, the mission time; up to about 8 s on a loaded machine)
    assert 3.0 < gaps.max() < 12.0
    assert (gaps[gaps < 3.0] < 0.25).all()


def test_a_realtime_field_run_is_collected(router_restart_run, tmp_path):
    """cpf collect of a real-time run (its nodes' mission-time statistics): the router's
    restart leaves every row; the plant's reboot leaves a gap, named."""
    from cpf.cli import main
    run_dir, _ = router_restart_run
    out = tmp_path / "collected"
    assert main(["collect", str(run_dir), "--out", str(out), "--no-plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mode"] == "realtime" and metrics["status"].startswith("partial: plant-3 has no rows")
    assert DURATION_S - 6.0 < metrics["sim_time_s"] < DURATION_S   # the gap's ticks are not in it


def test_a_rebooted_vehicle_is_brought_up_again_and_rejoins_the_mission(router_restart_run):
    """Vehicle 3's flight controller rebooted (disarmed, its clock at t = 0): its autopilot
    notices, brings it up again, sets its clock to the mission's tick; it runs to the end."""
    run_dir, codes = router_restart_run
    assert codes["plant-3b"] == 0 and codes["autopilot-3"] == 0
    assert "the vehicle restarted" in (run_dir / "autopilot-3.log").read_text()
    assert "joining the mission under way" in (run_dir / "plant-3b.log").read_text()
    stats = json.loads((run_dir / "raw" / "autopilot-3.json").read_text())
    assert stats["counts"]["vehicle_restarts"] == 1
    plant = json.loads((run_dir / "raw" / "plant-3.json").read_text())
    assert [e["kind"] for e in plant["events"] if e["kind"] in ("armed", "mode")] == ["armed", "mode"]
    assert not [e for e in plant["events"] if e["kind"] == "failsafe"]
    truth = _rows(run_dir, "plant-3")
    assert truth[-1, 0] == 299 and np.all(np.diff(truth[:, 0]) >= 1)   # rows go on after the gap
    rows = _rows(run_dir, "autopilot-3")
    assert rows[-1, 0] == 299

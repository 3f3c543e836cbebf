"""`cpf collect` of a field run made by real nodes: the router, two plants and two
autopilots of a 2-vehicle scenario started by hand in lockstep, each with its own run
directory (as on separate hosts), for 20 s of sim time; then those directories,
copied, split or damaged as a field run leaves them, collected. A complete one gives
what `cpf run` gives for the same scenario, byte for byte where it can.

Zenoh authentication is off: throwaway credentials are made per run directory, so
nodes with different run directories could not talk with them (a field deployment
uses [zenoh] auth = "files")."""
from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from cpf.cli import main
from runtime.node_io import RowLog
from runtime.ports import free_port_base
from test_collect_inputs import PAIR

NODES = {"shore": ["router"], "plant-1": ["plant", "--vehicle", "1"],
         "plant-2": ["plant", "--vehicle", "2"], "boat-1": ["autopilot", "--vehicle", "1"],
         "boat-2": ["autopilot", "--vehicle", "2"]}
NOT_REPRODUCIBLE = {"wall_time_s", "realtime_factor", "start_up_s", "cpu_s", "loop_cpu_us_per_tick",
                    "autopilot_time_split_s", "deadline_misses", "loop_jitter_p99_ms"}
COLLECT_ONLY = {"sources", "position_source", "gaps", "timeseries_gaps"}


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """(scenario, {host: its node's run directory}, cpf run's run directory)."""
    base = tmp_path_factory.mktemp("field")
    scenario = base / "pair.toml"
    scenario.write_text(PAIR + '[zenoh]\nauth = "off"\n')
    port = free_port_base([1, 2])
    hosts = {host: base / "hosts" / host for host in NODES}
    procs = [subprocess.Popen([sys.executable, "-m", "cpf.cli", *argv, "--scenario", str(scenario),
                               "--mode", "lockstep", "--run-dir", str(hosts[host]),
                               "--set", f"endpoints.base_port={port}"], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for host, argv in NODES.items()]
    try:
        errs = [p.communicate(timeout=120)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
            p.wait(10)
    assert [p.returncode for p in procs] == [0] * 5, errs
    ref = base / "ref"
    assert main(["run", str(scenario), "--mode", "lockstep", "--out", str(ref), "--quiet",
                 "--port-base", "auto", "--no-plots"]) == 0
    return scenario, hosts, ref


def _copy(field_run, dst, leave_out=()):
    """The hosts' directories copied under ``dst`` (as fetched from the hosts)."""
    for host, src in field_run[1].items():
        if host not in leave_out:
            shutil.copytree(src, dst / host)
    return {host: dst / host for host in field_run[1] if host not in leave_out}


def _digest(root) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _collect(capsys, *argv):
    code = main(["collect", *map(str, argv)])
    cap = capsys.readouterr()
    assert code == 0, cap.out + cap.err
    return cap.out


def _metrics(out) -> dict:
    return json.loads((out / "metrics.json").read_text())


def test_collected_field_nodes_give_what_cpf_run_gives(field_run, tmp_path, capsys):
    """Each node wrote its scenario.resolved.toml; collected from the hosts' copies
    (with plots), the files and numbers are cpf run's, the inputs untouched."""
    _, hosts, ref = field_run
    assert all((d / "scenario.resolved.toml").is_file() for d in hosts.values())
    field = tmp_path / "field"
    _copy(field_run, field)
    before = _digest(field)
    said = _collect(capsys, field, "--out", tmp_path / "out")
    out = tmp_path / "out"
    for name in ("timeseries.csv", "estimates.csv", "router.jsonl"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    got, want = _metrics(out), _metrics(ref)
    assert got["status"] == "completed" and got["mode"] == "lockstep"
    assert {k: v for k, v in got.items() if k not in NOT_REPRODUCIBLE | COLLECT_ONLY} == \
        {k: v for k, v in want.items() if k not in NOT_REPRODUCIBLE}
    assert sorted(p.name for p in (out / "plots").iterdir()) == [
        "communication.png", "errors.png", "links.png", "trajectories.png"]
    assert sorted(p.name for p in (out / "mavlink").iterdir()) == [
        "fc-1.tlog", "fc-2.tlog", "vehicle-1.tlog", "vehicle-2.tlog"]
    assert got["sources"]["missing"] == [] and len(got["sources"]["directories"]) == 5
    for host, names in (("shore", "router"), ("plant-2", "plant-2"), ("boat-1", "autopilot-1")):
        assert f"{field / host}: {names}" in said
    assert _digest(field) == before
    capsys.readouterr()
    assert main(["collect", str(field), "--out", str(out)]) == 2   # never overwritten
    assert "not empty" in capsys.readouterr().err


def test_one_directory_holding_every_node_collects_the_same(field_run, tmp_path, capsys):
    """The nodes of one host share a run directory: their raw/ and mavlink/ together."""
    one = tmp_path / "one"
    for src in field_run[1].values():
        shutil.copytree(src, one, dirs_exist_ok=True)
    _collect(capsys, one, "--out", tmp_path / "out", "--no-plots")
    assert (tmp_path / "out" / "timeseries.csv").read_bytes() == \
        (field_run[2] / "timeseries.csv").read_bytes()
    assert _metrics(tmp_path / "out")["sources"]["directories"] == {
        str(one.resolve()): ["router", "plant-1", "autopilot-1", "plant-2", "autopilot-2"]}


def test_a_missing_plant_directory_places_the_vehicle_where_it_reported_it_was(
        field_run, tmp_path, capsys):
    _copy(field_run, tmp_path / "field", leave_out=("plant-2",))
    said = _collect(capsys, tmp_path / "field", "--out", tmp_path / "out", "--no-plots")
    got, want = _metrics(tmp_path / "out"), _metrics(field_run[2])
    assert got["position_source"] == {"1": "truth", "2": "reported"}
    assert got["status"] == ("partial: plant-2 missing: vehicle 2's positions reported "
                             "(vehicle-2.tlog, ODOMETRY)")
    assert got["sources"]["missing"] == ["plant-2"] and got["reported_positions"]["vehicles"] == [2]
    assert "missing: plant-2" in said and "plant-2 missing" in said
    # the measured positions carry the sensors' noise (0.3 m): close to truth, not equal
    assert got["formation_error_rms_m"] != want["formation_error_rms_m"]
    assert got["formation_error_rms_m"] == pytest.approx(want["formation_error_rms_m"], abs=0.5)
    assert got["broadcasts"] == want["broadcasts"] and got["sim_time_s"] == want["sim_time_s"]
    ts = np.genfromtxt(tmp_path / "out" / "timeseries.csv", delimiter=",", names=True)
    assert np.isnan(ts["v_mps"][ts["vehicle"] == 2]).all()      # sway is not measured
    assert not np.isnan(ts["v_mps"][ts["vehicle"] == 1]).any()


def test_a_dead_autopilot_is_merged_as_far_as_its_rows_go_and_named(field_run, tmp_path, capsys):
    homes = _copy(field_run, tmp_path / "field")
    raw = homes["boat-2"] / "raw"
    (raw / "autopilot-2.f64").write_bytes((raw / "autopilot-2.f64").read_bytes()[:96 * 123])
    stats = json.loads((raw / "autopilot-2.json").read_text())
    stats.update(ended="failed: autopilot 2: no RELEASE(123) from the router in 30 s",
                 rows={"width": 12, "count": 123})
    (raw / "autopilot-2.json").write_text(json.dumps(stats))
    said = _collect(capsys, tmp_path / "field", "--out", tmp_path / "out", "--no-plots")
    got = _metrics(tmp_path / "out")
    assert got["status"] == ("partial: autopilot-2 rows end at t = 12.3 s (ended: failed: "
                             "autopilot 2: no RELEASE(123) from the router in 30 s)")
    assert got["sim_time_s"] == pytest.approx(12.3) and "autopilot-2 rows end at t = 12.3 s" in said
    rows = (tmp_path / "out" / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 123


def test_a_restarted_autopilot_leaves_a_gap_the_rows_after_it_continue(field_run, tmp_path, capsys):
    """Its first instance killed at tick 80, the second from tick 120 on (RowLog appends):
    the time series has no rows for 8-12 s, the metrics cover the ticks there are."""
    homes = _copy(field_run, tmp_path / "field")
    raw = homes["boat-2"] / "raw"
    rows = np.fromfile(raw / "autopilot-2.f64", dtype="<f8").reshape(-1, 12)
    stats = json.loads((raw / "autopilot-2.json").read_text())
    for name in ("autopilot-2.f64", "autopilot-2.json"):
        (raw / name).unlink()
    first = RowLog(homes["boat-2"], "autopilot-2")
    for r in rows[:80]:
        first.append(tuple(r))
    first._flush()
    first._file.close()                                  # SIGKILL: no report
    second = RowLog(homes["boat-2"], "autopilot-2")      # the restart appends
    for r in rows[120:]:
        second.append(tuple(r))
    second.close({k: v for k, v in stats.items() if k not in ("rows", "instances")})
    _collect(capsys, tmp_path / "field", "--out", tmp_path / "out", "--no-plots")
    got = _metrics(tmp_path / "out")
    assert got["timeseries_gaps"] == [[8.0, 12.0]]
    assert got["gaps"] == [{"node": "autopilot-2", "t_s": [8.0, 12.0], "ticks": 40}]
    assert got["status"] == "partial: autopilot-2 has no rows for t = 8-12 s (1 restart)"
    assert got["sources"]["nodes"]["autopilot-2"]["instances"] == 2
    t = np.loadtxt(tmp_path / "out" / "timeseries.csv", delimiter=",", skiprows=1, usecols=0)
    assert len(t) == 2 * 160 and t[2 * 79] == pytest.approx(7.9) and t[2 * 80] == pytest.approx(12.0)
    assert got["sim_time_s"] == pytest.approx(16.0) and got["formation_error_rms_m"] > 0


def test_collect_help_explains_both_modes():
    out = subprocess.run([sys.executable, "-m", "cpf.cli", "collect", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for words in ("PATH [PATH ...]", "--scenario", "--out", "--no-plots", "runs/<name>-collected",
                  "cpf collect RUN_DIR", "killed", "partial", "position_source", "never overwritten"):
        assert words in out.stdout, words


def test_nodes_killed_mid_run_leave_what_collect_reads(field_run, tmp_path, capsys):
    """SIGKILL of autopilot 2 and of the router once autopilot 2 has flushed a block
    (no report from either), SIGTERM to the rest: the killed autopilot's rows read to
    its last block, the router's ledger to its last batch, both named."""
    import signal
    import time
    scenario = tmp_path / "long.toml"
    scenario.write_text(field_run[0].read_text().replace("duration_s = 20.0", "duration_s = 600.0"))
    port = free_port_base([1, 2])
    hosts = {host: tmp_path / "field" / host for host in NODES}
    procs = {host: subprocess.Popen([sys.executable, "-m", "cpf.cli", *argv, "--scenario",
                                     str(scenario), "--mode", "lockstep", "--run-dir",
                                     str(hosts[host]), "--set", f"endpoints.base_port={port}"],
                                    cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for host, argv in NODES.items()}
    try:
        flushed = hosts["boat-2"] / "raw" / "autopilot-2.json"
        ledger = hosts["shore"] / "router.jsonl"
        deadline = time.monotonic() + 90
        while not (flushed.exists() and ledger.exists() and ledger.stat().st_size):
            assert time.monotonic() < deadline, "no first flush within 90 s"
            assert all(p.poll() is None for p in procs.values()), "a node ended early"
            time.sleep(0.05)
        procs["boat-2"].kill()
        procs["shore"].kill()
        for host in ("plant-1", "plant-2", "boat-1"):
            procs[host].send_signal(signal.SIGTERM)
        codes = {host: p.wait(30) for host, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
            p.wait(10)
    assert codes["boat-2"] == codes["shore"] == -signal.SIGKILL
    assert json.loads(flushed.read_text())["ended"] == "running"          # its first flush's
    assert not (hosts["shore"] / "raw" / "router.json").exists()
    _collect(capsys, tmp_path / "field", "--out", tmp_path / "out", "--no-plots")
    got = _metrics(tmp_path / "out")
    rows = got["sources"]["nodes"]["autopilot-2"]["rows"]
    assert rows > 0    # as far as its last flush (a block, or FLUSH_S of wall time)
    assert f"autopilot-2 rows end at t = {rows / 10:g} s (ended: no report (killed?))" in got["status"]
    assert "router left no raw/router.json (killed?)" in got["status"]
    assert "plant-1 " in got["status"] and "stopped: SIGTERM" in got["status"]
    assert got["sim_time_s"] == pytest.approx(rows / 10) and got["messages_submitted"] > 0

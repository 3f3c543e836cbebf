"""`cpf collect` of field node directories, in this process: rows that survive any ending
(runtime/node_io.py: a SIGKILLed node's, a restarted node's), reported positions from a
tlog, and every hostile input refused by name (exit 2, nothing written) or skipped and
counted. The node directories are made from an in-process run's rows, as the nodes
write them (tests/test_collect_field.py collects those of real nodes)."""
from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from conftest import PAPER
from cpf.cli import main
from runtime.config import load_scenario
from runtime.node_io import KILLED, RowLog, read_rows

PAIR = f'''base = "{PAPER / "strategy2-event.toml"}"
[run]
name = "field-pair"
duration_s = 20.0
[[vehicles]]
id = 1
model = "{PAPER.parent / "vehicles" / "sirene.toml"}"
lane_offset_m = 0.0
initial = {{ x_m = -20.0, y_m = -15.0, heading_deg = 45.0 }}
[[vehicles]]
id = 2
model = "{PAPER.parent / "vehicles" / "sirene.toml"}"
lane_offset_m = 10.0
initial = {{ x_m = -30.0, y_m = 20.0, heading_deg = 0.0 }}
[topology]
edges = [[1, 2]]
'''


# ---- rows that survive any ending -------------------------------------------------------

def _write(log: RowLog, ticks, value: float) -> None:
    for k in ticks:
        log.append((k, value, -value))


def _killed(log: RowLog, torn: bytes = b"") -> None:
    """What SIGKILL leaves: the rows flushed so far, no close, maybe a row cut short."""
    log._flush()
    log._file.close()
    if torn:
        with log.path.open("ab") as f:
            f.write(torn)


def test_a_sigkilled_node_leaves_rows_its_json_says_how_to_read(tmp_path):
    log = RowLog(tmp_path, "plant-1")
    _write(log, range(int(1.5 * RowLog.BLOCK)), 1.0)   # one block flushed, half held
    stats = json.loads(log.json.read_text())           # written at the first flush
    assert stats["ended"] == "running" and stats["rows"] == {"width": 3, "count": None}
    log._file.close()                                  # killed: the held rows are lost
    with log.path.open("ab") as f:
        f.write(b"\x00" * 13)                          # and a write cut short
    rows, stats = read_rows(tmp_path, "plant-1")
    assert rows.shape == (RowLog.BLOCK, 3) and rows[-1, 0] == RowLog.BLOCK - 1
    assert stats["read"]["torn_bytes"] == 13 and stats["read"]["rows"] == RowLog.BLOCK


def test_a_restarted_node_appends_and_keeps_the_earlier_instances(tmp_path):
    first = RowLog(tmp_path, "autopilot-2")
    _write(first, range(100), 1.0)
    _killed(first, torn=b"\x01" * 7)                   # SIGKILL, a torn row
    second = RowLog(tmp_path, "autopilot-2")           # a restart: appends
    _write(second, range(150, 200), 2.0)
    second.close({"ended": "completed", "steps": 50})
    third_ended = "failed: no measurement"
    third = RowLog(tmp_path, "autopilot-2")
    _write(third, range(230, 240), 3.0)
    third.close({"ended": third_ended, "steps": 10})
    rows, stats = read_rows(tmp_path, "autopilot-2")
    ticks = rows[:, 0].tolist()
    assert ticks == list(range(100)) + list(range(150, 200)) + list(range(230, 240))
    assert rows[99, 1] == 1.0 and rows[100, 1] == 2.0 and rows[-1, 1] == 3.0
    assert stats["ended"] == third_ended and stats["steps"] == 10 and stats["rows"]["count"] == 160
    one, two, three = stats["instances"]
    assert one["ended"] == KILLED and one["rows"] == 100 and one["torn_bytes"] == 7
    assert two["ended"] == "completed" and two["first_row"] == 100 and two["rows"] == 50
    assert two["stats"]["steps"] == 50                 # the earlier report is kept, not lost
    assert three == dict(three, first_row=150, rows=10, ended=third_ended)
    assert stats["read"]["instances"] == 3 and stats["read"]["overlap_rows"] == 0


def test_ticks_that_go_back_keep_the_newest_instance_and_count_the_overlap(tmp_path):
    first = RowLog(tmp_path, "plant-1")
    _write(first, range(100), 1.0)
    first.close({"ended": "stopped: SIGTERM"})
    second = RowLog(tmp_path, "plant-1")               # its clock restarted at tick 60
    _write(second, range(60, 120), 2.0)
    _killed(second)
    rows, stats = read_rows(tmp_path, "plant-1")
    assert rows[:, 0].tolist() == list(range(120))
    assert rows[59, 1] == 1.0 and rows[60, 1] == 2.0
    assert stats["read"]["overlap_rows"] == 40 and stats["read"]["rows"] == 120


def test_a_node_that_died_before_its_first_flush_leaves_no_rows_and_no_json(tmp_path):
    log = RowLog(tmp_path, "estimates-1")
    log._file.close()
    assert log.path.stat().st_size == 0 and not log.json.exists()


# ---- reported positions from a tlog -------------------------------------------------------

def test_reported_positions_from_odometry_and_from_global_position(tmp_path):
    from comms.mavlink_codec import PLANT_COMPONENT, MavlinkCodec
    from comms.mavlink_udp import TlogWriter
    from comms.tlog_reader import reported_states
    from runtime.signals import Measurement
    codec, epoch, dt = MavlinkCodec(2, PLANT_COMPONENT), 1_700_000_000_000_000, 100_000
    odo, glob = tmp_path / "odo.tlog", tmp_path / "glob.tlog"
    with TlogWriter(odo, epoch) as w:
        for k in range(5):
            w.write(k * dt, codec.encode_measurement(Measurement(k * dt, 1.0 * k, -2.0, 0.5, 1.2, 0.01)))
        w.write(5 * dt, MavlinkCodec(3, PLANT_COMPONENT).encode_measurement(   # another vehicle
            Measurement(5 * dt, 99.0, 99.0, 0.0, 0.0, 0.0)))
    with odo.open("ab") as f:
        f.write(b"\x00\x00\x00")                                            # a torn record
    states, kind, counts = reported_states(odo, 2, dt, epoch, (38.0, -9.0))
    assert kind == "ODOMETRY" and sorted(states) == [0, 1, 2, 3, 4] and counts["torn_bytes"] == 3
    x, y, psi, u, v, r = states[3]
    assert (x, y, u) == (3.0, -2.0, pytest.approx(1.2)) and psi == pytest.approx(0.5) and np.isnan(v)
    with TlogWriter(glob, epoch) as w:                 # a stock boat: no ODOMETRY
        for k in range(3):
            w.write(k * dt + 10, codec.encode_attitude(k * dt, 0.25, 0.02))
            w.write(k * dt + 20, codec.encode_global_position(k * dt, 5.0 * k, 3.0, 0.25, 1.0, 0.0,
                                                              38.0, -9.0, 0.0))
    states, kind, _ = reported_states(glob, 2, dt, epoch, (38.0, -9.0))
    assert kind == "GLOBAL_POSITION_INT" and sorted(states) == [0, 1, 2]
    x, y, psi, u, v, r = states[2]
    assert x == pytest.approx(10.0, abs=0.02) and y == pytest.approx(3.0, abs=0.02)
    assert psi == pytest.approx(0.25, abs=1e-3) and r == pytest.approx(0.02) and np.isnan(u)


# ---- field node directories ---------------------------------------------------------------

def _inprocess(base, text: str):
    """An in-process run of scenario ``text``: (scenario file, metrics, its run dir)."""
    from cpf.run_command import write_outputs, writer
    from sil.runner.inprocess import simulate
    from types import SimpleNamespace
    scenario = base / "scenario.toml"
    scenario.write_text(text)
    loaded = load_scenario(scenario)
    ref = base / "ref"
    ref.mkdir()
    from comms.channel import LedgerFile
    ledger = LedgerFile(ref / "router.jsonl")
    result = simulate(loaded, recorder=writer(ref, loaded), ledger=ledger.write)
    ledger.write(result.channel.take_settled(float("inf")))
    ledger.close()
    metrics = write_outputs(ref, loaded, result, SimpleNamespace(mode="inprocess", no_plots=True))
    return scenario, metrics, ref


@pytest.fixture(scope="module")
def pair_run(tmp_path_factory):
    """The 2-vehicle scenario, 20 s in process."""
    return _inprocess(tmp_path_factory.mktemp("pair"), PAIR)


def node_dirs(root, pair_run, leave_out=()):
    """Per-host node directories as the nodes write them, from the run's rows: shore
    (router), boat-<i> (plant-i and autopilot-i, one run directory), each with its
    scenario.resolved.toml; ``leave_out``: nodes not written."""
    import csv
    from sil.runner.nodes import write_resolved_scenario
    scenario, metrics, ref = pair_run
    loaded = load_scenario(scenario)
    ids = sorted(v.id for v in loaded.scenario.vehicles)
    with (ref / "timeseries.csv").open() as f:
        rows = [[float(x) for x in r] for r in list(csv.reader(f))[1:]]
    with (ref / "estimates.csv").open() as f:
        est = [[float(x) for x in r] for r in list(csv.reader(f))[1:]]
    homes = {"router": root / "shore", **{i: root / f"boat-{i}" for i in ids}}
    for home in homes.values():
        home.mkdir(parents=True)
        write_resolved_scenario(loaded, home)
    for i in ids:
        mine = [r for r in rows if r[1] == i]
        for name, part in ((f"plant-{i}", slice(2, 8)), (f"autopilot-{i}", slice(8, None))):
            if name in leave_out:
                continue
            log = RowLog(homes[i], name)
            for r in mine:
                log.append((round(r[0] * 10), *r[part]))
            log.close({"ended": "completed", "steps": 5 * len(mine), "saturated_steps": 0})
        if f"autopilot-{i}" not in leave_out:
            log = RowLog(homes[i], f"estimates-{i}")
            for t, v, nb, own, other in est:
                if v == i:
                    log.append((round(t * 10), nb, own, other))
            log.close({})
    if "router" not in leave_out:
        shutil.copyfile(ref / "router.jsonl", homes["router"] / "router.jsonl")
        (homes["router"] / "raw").mkdir()
        counts = {k: metrics[k] for k in metrics if k.startswith("messages_")}
        (homes["router"] / "raw" / "router.json").write_text(json.dumps(
            dict(counts, ended="completed", rejected={}, clock_rejected={},
                 cpu={"user_s": 0.5, "sys_s": 0.1})))
    return homes


def collect(capsys, *argv) -> tuple[int, str]:
    code = main(["collect", *map(str, argv), "--no-plots"])
    cap = capsys.readouterr()
    return code, cap.out + cap.err


def test_collected_node_directories_give_the_run_s_files_and_numbers(tmp_path, pair_run, capsys):
    _, metrics, ref = pair_run
    node_dirs(tmp_path / "field", pair_run)
    code, said = collect(capsys, tmp_path / "field", "--out", tmp_path / "out")
    assert code == 0, said
    out = tmp_path / "out"
    for name in ("timeseries.csv", "estimates.csv", "router.jsonl"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    got = json.loads((out / "metrics.json").read_text())
    for key in ("formation_error_rms_m", "pf_error_final_m", "coordination_error_final",
                "broadcasts", "estimator_desync_max", "messages_delivered", "sim_time_s"):
        assert got[key] == metrics[key], key
    assert got["status"] == "completed" and got["position_source"] == {"1": "truth", "2": "truth"}
    assert got["sources"]["missing"] == [] and "boat-2: plant-2, autopilot-2" in said


def test_three_vehicles_two_estimate_rows_a_tick(tmp_path, capsys):
    """Vehicle 1 has two neighbours: its estimates have two rows a tick."""
    run = _inprocess(tmp_path, f'base = "{PAPER / "strategy2-event.toml"}"\n'
                               '[run]\nduration_s = 20.0\n')
    node_dirs(tmp_path / "field", run)
    code, said = collect(capsys, tmp_path / "field", "--out", tmp_path / "out")
    assert code == 0, said
    for name in ("timeseries.csv", "estimates.csv", "router.jsonl"):
        assert (tmp_path / "out" / name).read_bytes() == (run[2] / name).read_bytes(), name
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"] == "completed"


def _refused(code: int, said: str, tmp_path, *named: str) -> None:
    assert code == 2 and "Traceback" not in said, said
    for word in named:
        assert word in said, (word, said)
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if ".collecting-" in p.name]   # no scratch left


@pytest.mark.parametrize("case", ["no such path", "a file", "no node files", "two runs",
                                  "garbage json", "huge json", "json of another width",
                                  "rows of another width", "a node twice", "two whole runs",
                                  "out inside",
                                  "out exists", "no autopilot"])
def test_hostile_inputs_are_refused_by_name_and_nothing_is_written(tmp_path, pair_run, capsys, case):
    field = tmp_path / "field"
    homes = node_dirs(field, pair_run)
    paths, named, out = [field], [], tmp_path / "out"
    if case == "no such path":
        paths, named = [tmp_path / "nowhere"], ["not found", "nowhere"]
    elif case == "a file":
        paths, named = [homes[1] / "scenario.resolved.toml"], ["not a directory"]
    elif case == "no node files":
        (tmp_path / "empty" / "sub").mkdir(parents=True)
        paths, named = [tmp_path / "empty"], ["holds no node files"]
    elif case == "two runs":
        s = homes[2] / "scenario.resolved.toml"
        s.write_text(s.read_text().replace('name = "field-pair"', 'name = "other-run"'))
        named = ["two different runs", "other-run", "field-pair", "boat-2"]
    elif case == "garbage json":
        (homes[1] / "raw" / "plant-1.json").write_text("{not json")
        named = ["plant-1.json", "not valid JSON"]
    elif case == "huge json":
        with (homes[2] / "raw" / "autopilot-2.json").open("wb") as f:
            f.truncate(3 * 2**30)                       # sparse: 3 GiB, nothing stored
        named = ["autopilot-2.json", "at most 64 MiB"]
    elif case == "json of another width":
        js = homes[1] / "raw" / "plant-1.json"
        js.write_text(js.read_text().replace('"width": 7', '"width": 12'))
        named = ["plant-1.json", "12 columns", "a plant row has 7"]
    elif case == "rows of another width":   # a plant file holding autopilot rows
        shutil.copyfile(homes[2] / "raw" / "autopilot-2.f64", homes[2] / "raw" / "plant-2.f64")
        (homes[2] / "raw" / "plant-2.json").unlink()
        named = ["plant-2.f64", "tick"]
    elif case == "a node twice":
        shutil.copytree(homes[1], field / "boat-1-copy")
        named = ["plant-1 found in both", "boat-1-copy"]
    elif case == "two whole runs":   # every node twice, of another run: named as such
        for host, home in list(homes.items()):
            copy = field / f"{home.name}-day2"
            shutil.copytree(home, copy)
            s = copy / "scenario.resolved.toml"
            s.write_text(s.read_text().replace('name = "field-pair"', 'name = "day2"'))
        named = ["two different runs", "day2", "field-pair"]
    elif case == "out inside":
        out, named = field / "collected", ["inside", "never written to"]
    elif case == "out exists":
        out.mkdir()
        (out / "keep").write_text("mine")
        named = ["not empty", "never overwrites"]
    elif case == "no autopilot":
        shutil.rmtree(homes[2] / "raw")
        shutil.rmtree(homes[2] / "mavlink", ignore_errors=True)
        (homes[2] / "raw").mkdir()
        (homes[2] / "raw" / "plant-2.f64").write_bytes(b"")
        named = ["autopilot-2 missing"]
    code, said = collect(capsys, *paths, "--out", out)
    if case == "out exists":
        assert code == 2 and (out / "keep").read_text() == "mine" and len(list(out.iterdir())) == 1
        return
    if case == "out inside":
        assert code == 2 and not out.exists() and "inside" in said
        return
    _refused(code, said, tmp_path, *named)


def test_cut_files_are_read_as_far_as_they_go_and_counted(tmp_path, pair_run, capsys):
    """A row file cut mid-row with its json claiming more, a ledger cut mid-line and no
    raw/router.json (a router SIGKILLed): merged, each counted and named."""
    homes = node_dirs(tmp_path / "field", pair_run)
    f64 = homes[2] / "raw" / "autopilot-2.f64"
    f64.write_bytes(f64.read_bytes()[:96 * 150 + 40])      # 150 rows and a torn one
    ledger = homes["router"] / "router.jsonl"
    text = ledger.read_bytes()
    ledger.write_bytes(text[:len(text) // 2 + 7])          # cut mid-line
    (homes["router"] / "raw" / "router.json").unlink()
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "field").rglob("*")}
    code, said = collect(capsys, homes["router"], homes[1], homes[2], "--out", tmp_path / "out")
    assert code == 0, said
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["status"].startswith("partial: ") and "autopilot-2 rows end at t = 15 s" in m["status"]
    assert "router left no raw/router.json" in m["status"] and m["sim_time_s"] == 15.0
    node = m["sources"]["nodes"]["autopilot-2"]
    assert node["torn_bytes"] == 40 and node["missing_rows"] == 50 and node["rows"] == 150
    led = m["sources"]["nodes"]["router.jsonl"]
    assert led["partial_last_line"] == 1 and led["records"] == m["messages_submitted"] > 0
    assert (tmp_path / "out" / "router.jsonl").read_bytes() == text[:text.rfind(b"\n", 0, len(text) // 2 + 7) + 1]
    assert before == {p: p.stat().st_mtime_ns for p in (tmp_path / "field").rglob("*")}   # untouched


def test_a_missing_plant_places_its_vehicle_where_its_tlog_says(tmp_path, pair_run, capsys):
    """No plant-2 (a real boat): vehicle 2's positions from the autopilot's tlog."""
    from comms.mavlink_codec import PLANT_COMPONENT, MavlinkCodec
    from comms.mavlink_udp import TlogWriter
    from runtime.signals import Measurement
    homes = node_dirs(tmp_path / "field", pair_run, leave_out=("plant-2",))
    truth = np.loadtxt(pair_run[2] / "timeseries.csv", delimiter=",", skiprows=1)
    truth = truth[truth[:, 1] == 2]
    codec = MavlinkCodec(2, PLANT_COMPONENT)
    (homes[2] / "mavlink").mkdir()
    with TlogWriter(homes[2] / "mavlink" / "vehicle-2.tlog", 0) as w:
        for row in truth:
            k = round(row[0] * 10)
            w.write(k * 100_000, codec.encode_measurement(
                Measurement(k * 100_000, row[2], row[3], row[4], row[5], row[7])))
    code, said = collect(capsys, tmp_path / "field", "--out", tmp_path / "out")
    assert code == 0, said
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["position_source"] == {"1": "truth", "2": "reported"}
    assert m["status"] == "partial: plant-2 missing: vehicle 2's positions reported (vehicle-2.tlog, ODOMETRY)"
    assert m["sources"]["missing"] == ["plant-2"] and m["reported_positions"]["vehicles"] == [2]
    ref = pair_run[1]   # reported = truth to ODOMETRY's float32
    assert m["formation_error_rms_m"] == pytest.approx(ref["formation_error_rms_m"], rel=1e-5)
    assert "plant-2 missing" in said


def test_nodes_write_the_resolved_scenario_only_if_absent(tmp_path, pair_run):
    from sil.runner.nodes import write_resolved_scenario
    loaded = load_scenario(pair_run[0])
    write_resolved_scenario(loaded, tmp_path)
    assert load_scenario(tmp_path / "scenario.resolved.toml").scenario == loaded.scenario
    (tmp_path / "scenario.resolved.toml").write_text("# cpf run's\n")
    write_resolved_scenario(loaded, tmp_path)
    assert (tmp_path / "scenario.resolved.toml").read_text() == "# cpf run's\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.resolved.toml"]


def test_the_scenario_can_be_given_and_must_be_the_run_s(tmp_path, pair_run, capsys):
    homes = node_dirs(tmp_path / "field", pair_run)
    for home in homes.values():
        (home / "scenario.resolved.toml").unlink()
    code, said = collect(capsys, tmp_path / "field", "--out", tmp_path / "out")
    assert code == 2 and "--scenario" in said and not (tmp_path / "out").exists()
    other = tmp_path / "other.toml"
    other.write_text(PAIR.replace('"field-pair"', '"another"'))
    (homes[1] / "scenario.resolved.toml").write_text(
        (pair_run[0]).read_text())   # a node's own file: run field-pair
    code, said = collect(capsys, tmp_path / "field", "--scenario", other, "--out", tmp_path / "out")
    assert code == 2 and "two different runs" in said and "another" in said
    code, said = collect(capsys, tmp_path / "field", "--scenario", pair_run[0], "--out",
                         tmp_path / "out")
    assert code == 0, said
    assert os.path.isfile(tmp_path / "out" / "metrics.json")


def test_the_default_run_directory_is_made_once_and_a_refusal_leaves_none(
        tmp_path, pair_run, capsys, monkeypatch):
    homes = node_dirs(tmp_path / "field", pair_run)
    monkeypatch.chdir(tmp_path)
    f64 = homes[1] / "raw" / "autopilot-1.f64"
    good = f64.read_bytes()
    rows = np.frombuffer(good, dtype="<f8").reshape(-1, 12).copy()
    rows[150, 0] = 3.5                                   # a tick that is no tick, mid-file
    f64.write_bytes(rows.tobytes())
    code, said = collect(capsys, "field")
    assert code == 2 and "autopilot-1.f64: row 150 has tick 3.5" in said
    assert sorted(p.name for p in tmp_path.iterdir()) == ["field"]   # not even runs/
    f64.write_bytes(good)
    code, said = collect(capsys, "field")
    assert code == 0 and (tmp_path / "runs" / "field-pair-collected" / "metrics.json").is_file()
    code, said = collect(capsys, "field")
    assert code == 2 and "never overwrites" in said

"""``cpf sweep`` on the local pool: plan, validation before anything runs, resume, summary,
numbers equal to ``cpf run``, Ctrl-C."""
from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.errors import ConfigError
from runtime.sweep_file import load_sweep_file
from sil.sweeps import local_pool as sweep_exec
from sil.sweeps.plan import make_plan, parse_grid, parse_seeds, point_slug
from sil.sweeps.summary import METRICS

SCENARIO = PAPER / "strategy2-event.toml"
NOT_REPRODUCIBLE = {"wall_time_s", "realtime_factor"}
GRID = "coordination.epsilon2_m=0.5,1.0"


def sweep(out, *extra):
    return main(["sweep", str(SCENARIO), "--seeds", "1-2", "--grid", GRID, "--duration", "20",
                 "--jobs", "2", "--out", str(out), "--quiet", *extra])


@pytest.fixture(scope="module")
def done_sweep(tmp_path_factory):
    """A finished 2 settings x 2 seeds sweep (20 s runs); tests copy it before changing it."""
    out = tmp_path_factory.mktemp("sweep") / "out"
    assert sweep(out) == 0
    return out


def _copy(src, tmp_path):
    dst = tmp_path / "out"
    shutil.copytree(src, dst)
    return dst


def _count_launches(monkeypatch):
    launched = []
    real = sweep_exec.cpf_command

    def counting(args):
        launched.append(Path(args[args.index("--out") + 1]).name)
        return real(args)
    monkeypatch.setattr(sweep_exec, "cpf_command", counting)
    return launched


def _rows(out):
    with (out / "summary.csv").open() as f:
        return list(csv.DictReader(f))


# --- plan ---------------------------------------------------------------------------------

def test_plan_is_grid_times_seeds_with_stable_unique_ids():
    grid = [parse_grid("coordination.epsilon2_m=0.1,0.5,1"), parse_grid("coordination.mode=event,periodic")]
    plan = make_plan(SCENARIO, "inprocess", [1, 2, 3, 4], grid=grid)
    assert len(plan.points) == 6 and len(plan.runs) == 24
    ids = [r.run_id for r in plan.runs]
    assert len(set(ids)) == 24
    assert "coordination.epsilon2_m=0.5+coordination.mode=periodic-seed3" in ids
    # an id depends on its own overrides and seed only: another order, a grown grid, same ids
    grown = make_plan(SCENARIO, "inprocess", [4, 3, 2, 1, 5], grid=[
        parse_grid("coordination.epsilon2_m=2,1,0.5,0.1"), parse_grid("coordination.mode=periodic,event")])
    assert set(ids) < {r.run_id for r in grown.runs}
    assert make_plan(SCENARIO, "inprocess", [7]).runs[0].run_id == "base-seed7"


def test_override_sets_combine_with_the_grid_and_unsafe_values_get_a_hash():
    sets = [(("coordination.mode", "event"),), (("coordination.mode", "periodic"),)]
    plan = make_plan(SCENARIO, "inprocess", [1], grid=[parse_grid("environment.current_mps=[0.2, 0.1],[0.3, 0.0]")],
                     sets=sets)
    assert len(plan.runs) == 4
    for run in plan.runs:
        assert "/" not in run.run_id and " " not in run.run_id and "~" in run.run_id
    a = point_slug((("environment.current_mps", "[0.2, 0.1]"),))
    assert a == point_slug((("environment.current_mps", "[0.2, 0.1]"),))
    assert a != point_slug((("environment.current_mps", "[0.2,0.1]"),))


def test_seed_lists():
    assert parse_seeds("1-3,5, 9-10") == [1, 2, 3, 5, 9, 10]
    assert parse_seeds("4") == [4]


@pytest.mark.parametrize("text", ["5-1", "-3", "1-100000000", "a", "", "1-", "1,,2", "1.5"])
def test_hostile_seeds_are_refused(text):
    with pytest.raises(ConfigError):
        parse_seeds(text)


# --- validation: exit 2, nothing run, nothing written ---------------------------------------

BAD = [
    (["--seeds", "5-1"], "goes down"),
    (["--seeds", "-3"], "not a seed"),
    (["--seeds", "1-100000000"], "more than 10000"),
    (["--seeds", "1", "--grid", "coordination.bogus=1,2"], "coordination.bogus"),
    (["--seeds", "1", "--grid", "coordination.epsilon2_m=0.5,abc"], "coordination.epsilon2_m"),
    (["--seeds", "1", "--grid", "coordination.epsilon2_m="], "empty value list"),
    (["--seeds", "1", "--grid", "coordination.epsilon2_m=0.5,0.5"], "listed twice"),
    (["--seeds", "1", "--set", "outer_loop.delta_m=3"], "outer_loop.delta_m"),
    (["--seeds", "1", "--set", "run.seed=3"], "--seeds"),
    (["--seeds", "1", "--duration", "0.01"], "shorter than one control period"),
    (["--seeds", "1", "--jobs", "0"], "--jobs"),
    (["--seeds", "0-20000"], "more than 10000"),
    ([], "--seeds"),
]


@pytest.mark.parametrize("extra,named", BAD, ids=[" ".join(b[0]) or "no-seeds" for b in BAD])
def test_bad_input_exits_2_and_runs_nothing(tmp_path, capsys, monkeypatch, extra, named):
    launched = _count_launches(monkeypatch)
    code = main(["sweep", str(SCENARIO), "--out", str(tmp_path / "out"), "--quiet", *extra])
    assert code == 2
    assert named in capsys.readouterr().err
    assert launched == [] and not (tmp_path / "out").exists()


S = f'scenario = "{SCENARIO}"\n'
GARBAGE_FILES = [
    ("this is [not toml", "not valid TOML"),
    (S + 'seeds = "1-2"\nbogus = 1\n', "unknown key 'bogus'"),
    (S + "seeds = -4\n", "seeds"),
    (S + 'seeds = "9-2"\n', "goes down"),
    (S + 'seeds = "1"\n[grid]\ncoordination.epsilon2_m = []\n', "grid"),
    (S + 'seeds = "1"\n[grid]\ncoordination.epsilon2_m = 0.5\n', "grid"),
    ('scenario = "nowhere.toml"\nseeds = "1"\n', "not found"),
    (S + 'seeds = "1"\nmode = "realtime"\n', "mode"),
    (S + 'seeds = "1"\n[[points]]\ncoordination.mode = "sometimes"\n', "coordination.mode"),
    (S + 'seeds = "1"\npoints = [{}]\n', "points"),
    (b"\xff\xfe\x00garbage", "is not a text file (TOML expected)"),
]


@pytest.mark.parametrize("content,named", GARBAGE_FILES, ids=range(len(GARBAGE_FILES)))
def test_bad_sweep_file_exits_2_and_runs_nothing(tmp_path, capsys, monkeypatch, content, named):
    f = tmp_path / "sweep.toml"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    launched = _count_launches(monkeypatch)
    assert main(["sweep", "--file", str(f), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert named in capsys.readouterr().err
    assert launched == [] and not (tmp_path / "out").exists()


def test_sweep_file_reads_nested_keys_points_and_values(tmp_path):
    f = tmp_path / "sweep.toml"
    f.write_text(f'scenario = "{SCENARIO}"\nseeds = [3, 1]\nduration_s = 30\n'
                 'set = { "outer_loop.k_x_mps" = 0.4 }\n'
                 '[grid]\ncoordination.epsilon2_m = [0.5, 1]\n'
                 '[[points]]\ncoordination.mode = "event"\n'
                 '[[points]]\ncoordination.mode = "periodic"\nenvironment.current_mps = [0.2, 0.1]\n')
    spec = load_sweep_file(f)
    assert spec["seeds"] == "3,1" and spec["set"] == [("outer_loop.k_x_mps", "0.4")]
    assert spec["grid"] == [("coordination.epsilon2_m", ["0.5", "1"])]
    assert spec["points"][1] == (("coordination.mode", "periodic"),
                                 ("environment.current_mps", "[0.2, 0.1]"))
    plan = make_plan(spec["scenario"], "inprocess", parse_seeds(spec["seeds"]), grid=spec["grid"],
                     sets=spec["points"], fixed=spec["set"], duration_s=spec["duration_s"])
    assert len(plan.runs) == 2 * 2 * 2
    from sil.sweeps.plan import validate
    validate(plan)         # the values parse back to what the scenario accepts


def test_an_output_folder_that_is_not_a_sweep_is_refused(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "thesis.tex").write_text("years of work")
    assert sweep(out) == 2
    assert ".cpf-sweep" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


# --- running, summary, resume ---------------------------------------------------------------

def test_summary_has_one_row_per_run_with_overrides_seed_status_and_metrics(done_sweep):
    rows = _rows(done_sweep)
    assert [(r["coordination.epsilon2_m"], r["seed"]) for r in rows] == [
        ("0.5", "1"), ("0.5", "2"), ("1.0", "1"), ("1.0", "2")]
    assert list(rows[0]) == ["run_id", "coordination.epsilon2_m", "seed", "status", "exit_code",
                             *METRICS]
    assert all(r["status"] == "completed" and r["exit_code"] == "0" for r in rows)
    assert all(float(r["sim_time_s"]) == 20.0 for r in rows)
    # a looser trigger broadcasts less (the eps^2 rule): the summary carries the numbers
    by_eps = {e: [int(r["broadcasts_total"]) for r in rows if r["coordination.epsilon2_m"] == e]
              for e in ("0.5", "1.0")}
    assert max(by_eps["1.0"]) < min(by_eps["0.5"])
    plots = {p.name for p in (done_sweep / "plots").iterdir()}
    assert {"formation_error_rms_m.png", "broadcasts_total.png", "pf_error_final_m.png"} <= plots
    for row in rows:
        run = done_sweep / "runs" / row["run_id"]
        assert json.loads((run / "metrics.json").read_text())["seed"] == int(row["seed"])
        assert json.loads((run / "run.json").read_text())["spec"]["seed"] == int(row["seed"])


def test_a_run_has_the_numbers_of_cpf_run_with_the_same_seed(done_sweep, tmp_path):
    direct = tmp_path / "direct"
    assert main(["run", str(SCENARIO), "--mode", "inprocess", "--seed", "2", "--duration", "20",
                 "--set", "coordination.epsilon2_m=1.0", "--out", str(direct), "--quiet",
                 "--no-plots"]) == 0
    run = done_sweep / "runs" / "coordination.epsilon2_m=1.0-seed2"
    a = json.loads((direct / "metrics.json").read_text())
    b = json.loads((run / "metrics.json").read_text())
    assert {k: v for k, v in a.items() if k not in NOT_REPRODUCIBLE} == \
        {k: v for k, v in b.items() if k not in NOT_REPRODUCIBLE}
    assert (direct / "timeseries.csv").read_bytes() == (run / "timeseries.csv").read_bytes()


def test_resume_skips_completed_runs(done_sweep, tmp_path, monkeypatch):
    out = _copy(done_sweep, tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.json")}
    launched = _count_launches(monkeypatch)
    assert sweep(out) == 0
    assert launched == []
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.json")} == stamps
    assert len(_rows(out)) == 4


def test_a_run_left_incomplete_or_made_otherwise_is_redone(done_sweep, tmp_path, monkeypatch):
    out = _copy(done_sweep, tmp_path)
    killed = out / "runs" / "coordination.epsilon2_m=0.5-seed2"
    (killed / "metrics.json").unlink()          # what a SIGKILL of cpf run leaves
    (killed / "run.json").unlink()
    interrupted = out / "runs" / "coordination.epsilon2_m=1.0-seed1"
    m = json.loads((interrupted / "metrics.json").read_text())
    (interrupted / "metrics.json").write_text(json.dumps({**m, "status": "interrupted"}))
    launched = _count_launches(monkeypatch)
    assert sweep(out) == 0
    assert sorted(launched) == sorted([killed.name, interrupted.name])
    assert all(r["status"] == "completed" for r in _rows(out))
    # another spec (a --set for every run) in the same folder: every run is redone
    launched.clear()
    assert sweep(out, "--set", "coordination.k_xi_per_s=0.06") == 0
    assert len(launched) == 4
    assert all(r["coordination.k_xi_per_s"] == "0.06" for r in _rows(out))


def test_a_failed_run_is_recorded_and_does_not_stop_the_sweep(tmp_path):
    out = tmp_path / "out"
    blocker = out / "runs" / "coordination.epsilon2_m=0.5-seed1"
    blocker.mkdir(parents=True)
    (blocker / "notes.txt").write_text("not a run directory")   # cpf run refuses to replace it
    (out / ".cpf-sweep").write_text("")
    assert sweep(out) == 1
    rows = {r["run_id"]: r for r in _rows(out)}
    assert len(rows) == 4
    assert rows[blocker.name]["status"].startswith("failed") and rows[blocker.name]["exit_code"] == "2"
    assert (blocker / "notes.txt").read_text() == "not a run directory"
    assert sum(r["status"] == "completed" for r in rows.values()) == 3


def _processes_mentioning(text: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                state = (d / "stat").read_text().split()[2]
            except OSError:
                continue
            if text in cmd and state != "Z":
                pids.append(int(d.name))
    return pids


def test_ctrl_c_stops_every_run_keeps_finished_ones_and_writes_the_summary(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "sweep", str(SCENARIO), "--seeds", "1-12",
         "--duration", "300", "--jobs", "2", "--out", str(out), "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        while not list(out.glob("runs/*/run.json")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        assert list(out.glob("runs/*/run.json")), "no run finished within 90 s"
        time.sleep(0.3)                    # the next runs are under way
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    deadline = time.monotonic() + 10
    while _processes_mentioning(str(out)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _processes_mentioning(str(out)) == []
    rows = _rows(out)
    finished = {p.parent.name for p in out.glob("runs/*/metrics.json")
                if json.loads(p.read_text())["status"] == "completed"}
    assert finished and finished <= {r["run_id"] for r in rows if r["status"] == "completed"}
    assert len(rows) < 12                  # runs never started have no row
    assert all(r["status"] in ("completed", "interrupted") or r["status"].startswith("failed")
               for r in rows)


def test_a_killed_sweep_leaves_no_run_behind(tmp_path):
    """SIGKILL cannot be caught: each `cpf run` child dies with its sweep (PDEATHSIG
    via the hidden --supervised flag) and writes its run directory as interrupted."""
    out = tmp_path / "sweep"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "sweep", str(SCENARIO), "--seeds", "1-4",
         "--jobs", "2", "--duration", "5000", "--out", str(out), "--quiet"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60    # both runs under way: their status says so
        while len(list(out.glob("runs/*/metrics.json"))) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None
            time.sleep(0.1)
        assert len(list(out.glob("runs/*/metrics.json"))) == 2, "runs did not start"
    finally:
        proc.kill()
        proc.wait(timeout=10)
    deadline = time.monotonic() + 30
    while _processes_mentioning(str(out / "runs")) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _processes_mentioning(str(out / "runs")) == []
    statuses = [json.loads(m.read_text())["status"] for m in out.glob("runs/*/metrics.json")]
    assert len(statuses) == 2 and all(s == "interrupted" for s in statuses), statuses

"""The ``cpf`` command line: help, a run directory, and clear errors that write nothing."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import PAPER, ROOT
from cpf.cli import main

EXPECTED = {"metrics.json", "timeseries.csv", "scenario.resolved.toml", "plots", "router.jsonl",
            "estimates.csv", ".cpf-run"}
REQUIRED_METRICS = {
    "sim_time_s", "wall_time_s", "realtime_factor", "seed", "mode",
    "formation_error_rms_m", "formation_error_final_m", "pf_error_final_m",
    "pf_distance_sum_rms_m", "coordination_error_final", "current_error_final_mps",
    "broadcasts_total", "broadcasts", "broadcast_rate_turn_hz",
    "broadcast_rate_straight_hz", "saturation_fraction"}


def test_help_explains():
    out = subprocess.run([sys.executable, "-m", "cpf.cli", "run", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for word in ("--seed", "--duration", "--set", "--out", "--mode", "inprocess", "lockstep",
                 "realtime", "--port-base"):
        assert word in out.stdout


def test_run_writes_the_run_directory_and_is_repeatable(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out),
                 "--mode", "inprocess", "--duration", "40", "--quiet"]) == 0
    assert {p.name for p in out.iterdir()} == EXPECTED
    assert {p.name for p in (out / "plots").iterdir()} == {
        "trajectories.png", "errors.png", "communication.png", "links.png"}
    metrics = json.loads((out / "metrics.json").read_text())
    assert REQUIRED_METRICS <= set(metrics)
    assert metrics["sim_time_s"] == 40.0 and metrics["mode"] == "inprocess"
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 400          # header + vehicles x ticks
    # The resolved scenario repeats the run exactly.
    again = tmp_path / "again"
    assert main(["run", str(out / "scenario.resolved.toml"), "--out", str(again),
                 "--mode", "inprocess", "--no-plots", "--quiet"]) == 0
    assert (again / "timeseries.csv").read_bytes() == (out / "timeseries.csv").read_bytes()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out),
                 "--mode", "inprocess", "--duration", "1", "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"


BAD_INPUTS = [
    (["--set", "outer_loop.delta_m=3"], "outer_loop.delta_m"),
    (["--set", "coordination.bogus=1"], "coordination.bogus"),
    (["--set", "run.seed=\"one\""], "run.seed"),
    (["--set", "nonsense"], "dotted.key=value"),
    (["--duration", "-5"], "run.duration_s"),
    (["--duration", "0.01"], "shorter than one control period"),
    (["--set", "vehicles.1.lane_offset_m=35"], "vehicles[1].lane_offset_m"),     # R = 30 m
    (["--set", "topology.edges=[[1, 2], [1, 3], [2, 1]]"], "listed twice"),
]


@pytest.mark.parametrize("extra,named", BAD_INPUTS)
def test_bad_input_exits_2_names_the_key_and_writes_nothing(tmp_path, capsys, extra, named):
    out = tmp_path / "run"
    code = main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out),
                 "--mode", "inprocess", *extra])
    assert code == 2
    assert named in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content,named", [
    (None, "not found"),
    ("this is [not toml", "not valid TOML"),
])
def test_bad_scenario_file(tmp_path, capsys, content, named):
    path = tmp_path / "s.toml"
    if content is not None:
        path.write_text(content)
    assert main(["run", str(path), "--out", str(tmp_path / "run")]) == 2
    assert named in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def _run(out, *extra):
    return main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out), "--mode",
                 "inprocess", "--duration", "1", "--quiet", "--no-plots", *extra])


def test_overwrite_replaces_only_a_run_directory(tmp_path, capsys):
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "thesis.tex").write_text("years of work")
    assert _run(thesis, "--overwrite") == 2
    assert "not made by 'cpf run'" in capsys.readouterr().err
    assert (thesis / "thesis.tex").read_text() == "years of work"
    run = tmp_path / "run"
    assert _run(run) == 0 and _run(run, "--overwrite") == 0      # a run's own: replaced
    assert json.loads((run / "metrics.json").read_text())["status"] == "completed"


@pytest.mark.parametrize("where", [".", "..", "~", "/"])
def test_overwrite_never_touches_the_current_home_or_root_directory(tmp_path, monkeypatch,
                                                                    capsys, where):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / ".cpf-run").write_text("forged marker")     # even a marker does not make it a run's
    (work / "keep.txt").write_text("keep")
    (tmp_path / "a" / ".cpf-run").write_text("forged marker")
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(work))
    assert _run(where, "--overwrite") == 2
    assert "refused" in capsys.readouterr().err
    assert (work / "keep.txt").read_text() == "keep"


def test_bad_out_paths_exit_2_with_a_message(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert _run(a_file) == 2 and "is a file" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if os.geteuid() != 0:                               # root may write anywhere
        assert _run(locked / "run") == 2 and "cannot create" in capsys.readouterr().err
    assert a_file.read_text() == "x"


def test_a_stop_while_a_completed_run_writes_its_outputs_names_its_directory(
        tmp_path, monkeypatch, capsys):
    """Ctrl-C after the run, as its outputs are written: 130, and the message says where
    they are, not that the run never started; a stop in the loading still says that."""
    import cpf.run_command as run_command

    def interrupted(*_args):
        raise KeyboardInterrupt
    monkeypatch.setattr(run_command, "write_outputs", interrupted)
    out = tmp_path / "run"
    assert main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out), "--mode",
                 "inprocess", "--duration", "2", "--quiet", "--no-plots"]) == 130
    assert f"interrupted; what was written is in {out}" in capsys.readouterr().err
    monkeypatch.setattr(run_command, "load_scenario", interrupted)
    assert main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(tmp_path / "r2"),
                 "--quiet"]) == 130
    assert "interrupted before the run started" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists()


def test_an_interrupted_inprocess_run_keeps_what_it_recorded(tmp_path, monkeypatch):
    import sil.runner.inprocess as inprocess
    calls = {"n": 0}
    real = inprocess.quantize_measurement

    def interrupt_at_tick_25(m):
        calls["n"] += 1
        if calls["n"] == 3 * 25 + 3:
            raise KeyboardInterrupt
        return real(m)
    monkeypatch.setattr(inprocess, "quantize_measurement", interrupt_at_tick_25)
    out = tmp_path / "run"
    assert main(["run", str(PAPER / "strategy2-event.toml"), "--out", str(out), "--mode",
                 "inprocess", "--duration", "10", "--quiet"]) == 130
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and 2.0 <= metrics["sim_time_s"] <= 2.6
    assert len((out / "timeseries.csv").read_text().splitlines()) == 1 + 3 * round(
        metrics["sim_time_s"] * 10)

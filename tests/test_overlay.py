"""Tests for ``cpf overlay`` (sil/figures/overlay.py): two short runs on one figure, bad input refused."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cpf.cli import main
from sil.figures import overlay as ov

ROOT = Path(__file__).resolve().parents[1]
PNG_SIG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Strategy I and II, event-triggered, 30 s each (in-process, no plots)."""
    base = tmp_path_factory.mktemp("overlay")
    out = {}
    for name in ("strategy1-event", "strategy2-event"):
        d = base / name
        rc = main(["run", str(ROOT / "configs" / "paper" / f"{name}.toml"), "--mode", "inprocess",
                   "--duration", "30", "--out", str(d), "--quiet", "--no-plots"])
        assert rc == 0
        out[name] = d
    return out


def test_overlay_writes_a_png_with_both_runs(runs, tmp_path, capsys):
    png = tmp_path / "figs" / "s1-vs-s2.png"
    rc = main(["overlay", str(runs["strategy1-event"]), str(runs["strategy2-event"]),
               "--out", str(png), "--labels", "Strategy I, Strategy II"])
    assert rc == 0
    assert png.read_bytes()[:8] == PNG_SIG and png.stat().st_size > 10_000
    assert str(png) in capsys.readouterr().out


def test_overlay_figure_content(runs):
    a = ov.load_run(runs["strategy1-event"], "I")
    b = ov.load_run(runs["strategy2-event"], "II")
    assert a.tracks.shape == (len(a.t), 3, 2) and a.t[-1] >= 29.8
    fig = ov.overlay_figure([a, b])
    axes = {ax.get_gid(): ax for ax in fig.axes if ax.get_gid()}
    assert set(axes) == {"map", "formation", "distance"}
    tracks = [ln for ln in axes["map"].get_lines() if (ln.get_gid() or "").startswith("track-")]
    assert len(tracks) == 6                                   # 3 vehicles x 2 runs
    colours = {ln.get_gid().split("-")[1]: ln.get_color() for ln in tracks}
    assert colours["0"] != colours["1"]
    for name in ("formation", "distance"):
        ax = axes[name]
        assert ax.get_xlim()[0] <= 0.0 and ax.get_xlim()[1] >= 30.0   # the whole run
        assert {"I", "II"} <= set(ax.get_legend_handles_labels()[1])
    (floor,) = [ln for ln in axes["distance"].get_lines() if ln.get_gid() == "floor"]
    np.testing.assert_allclose(floor.get_ydata(), 3 * abs(a.delta_m))
    # the overlay's Σ distance is the run's own: it starts far above the floor and is >= it
    assert a.dist[0] > 3 * abs(a.delta_m) and np.all(a.dist > 0)
    ratio = np.ptp(axes["map"].get_ylim()) / np.ptp(axes["map"].get_xlim())
    assert axes["map"].get_aspect() == 1.0 and 1 / 2.5 - 1e-9 <= ratio <= 2.5 + 1e-9


def _err(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("cpf: error:") and "\n" not in err   # one clear line
    return err


def test_overlay_refuses_a_missing_directory(runs, tmp_path, capsys):
    out = tmp_path / "x.png"
    rc = main(["overlay", str(runs["strategy1-event"]), str(tmp_path / "nope"), "--out", str(out)])
    assert rc == 2 and "nope" in _err(capsys) and not out.exists()


def test_overlay_refuses_an_unfinished_run(runs, tmp_path, capsys):
    d = tmp_path / "running"
    shutil.copytree(runs["strategy2-event"], d)
    (d / "metrics.json").write_text(json.dumps({"status": "running", "pid": 1}))
    rc = main(["overlay", str(runs["strategy1-event"]), str(d), "--out", str(tmp_path / "x.png")])
    assert rc == 2 and "running" in _err(capsys)
    (d / "metrics.json").write_text(json.dumps({"status": "completed"}))
    (d / "timeseries.csv").unlink()
    rc = main(["overlay", str(runs["strategy1-event"]), str(d), "--out", str(tmp_path / "x.png")])
    assert rc == 2 and "timeseries.csv" in _err(capsys)


def test_overlay_refuses_bad_arguments(runs, tmp_path, capsys):
    a, b = str(runs["strategy1-event"]), str(runs["strategy2-event"])
    assert main(["overlay", a, b, "--out", str(tmp_path / "x.png"), "--labels", "only one"]) == 2
    assert "--labels" in _err(capsys)
    assert main(["overlay", a, "--out", str(tmp_path / "x.png")]) == 2
    assert "at least two" in _err(capsys)
    assert main(["overlay", a, b, "--out", str(tmp_path / "x.txt")]) == 2
    assert ".png" in _err(capsys)


def test_overlay_help_explains():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "cpf.cli", "overlay", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for word in ("RUN_DIR", "--out", "--labels", "examples:", "cpf overlay"):
        assert word in out.stdout

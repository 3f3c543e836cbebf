"""A run directory (docs/design.md section 9): written at ``--out`` as the run goes, and
readable however the run ends.

``prepare_out_dir`` checks ``--out`` before anything runs and marks the directory as
a run's (``.cpf-run``): ``--overwrite`` replaces only a directory a previous run made,
never the current directory, one of its parents, the home directory or ``/``. The
run writes into it directly, so an interrupted or failed run (or one whose harness was
killed) leaves what it recorded; metrics.json says how it ended (``status``).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from autopilot.build import centre_path, lanes
from runtime.config import LoadedScenario
from runtime.errors import ConfigError
from sil.metrics import compute_metrics, derived_series
from sil.record import COLUMNS

MARKER = ".cpf-run"


def default_out_dir(loaded: LoadedScenario, root: Path = Path("runs")) -> Path:
    """runs/<name>-seed<N>, with -2, -3, ... appended rather than overwrite a run."""
    base = root / f"{loaded.scenario.run.name}-seed{loaded.scenario.run.seed}"
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


def _protected(path: Path) -> str | None:
    """Why ``path`` may never be replaced, or None."""
    cwd, home = Path.cwd().resolve(), Path.home().resolve()
    if path == cwd or path in cwd.parents:
        return "it is the current directory or one of its parents"
    if path == home or path == Path(path.anchor):
        return "it is the home directory or the file-system root"
    return None


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Make ``out`` ready for a run, or raise ConfigError (exit 2) with nothing touched."""
    path = Path(out).expanduser().resolve()
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a directory")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise ConfigError(f"--out {out}: directory exists and is not empty "
                              "(choose another --out or pass --overwrite)")
        why = _protected(path)
        if why is not None:
            raise ConfigError(f"--out {out} --overwrite: refused, {why}")
        if not (path / MARKER).is_file():
            raise ConfigError(f"--out {out} --overwrite: refused, it was not made by 'cpf run' "
                              f"(no {MARKER} in it): nothing was deleted")
        shutil.rmtree(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        (path / MARKER).write_text(f"made by cpf run, pid {os.getpid()}\n")
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the run directory ({exc.strerror})") from None
    return path


def write_status(out: Path, metrics: dict) -> None:
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")


def by_vehicle(cols: dict[str, np.ndarray], ids) -> dict[str, np.ndarray]:
    """Reshape the long time series into (T, n) arrays, one column per vehicle id."""
    order = np.lexsort((cols["vehicle"], cols["t_s"]))
    n = len(ids)
    return {k: cols[k][order].reshape(-1, n) for k in COLUMNS}


def analyse(loaded: LoadedScenario, cols, *, mode, wall_time_s, sim_time_s,
            saturated_steps, plant_steps):
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    v = by_vehicle(cols, ids)
    offsets = {x.id: x.lane_offset_m for x in scn.vehicles}
    centre = centre_path(scn)
    derived = derived_series(v, ids, offsets, centre, scn.outer_loop.delta_m,
                             scn.topology.edges)
    t = v["t_s"][:, 0]
    metrics = compute_metrics(v, derived, t, 1.0 / scn.run.control_rate_hz,
                              scn.environment.current_mps, scn.run.seed, mode,
                              wall_time_s, sim_time_s, saturated_steps, plant_steps, ids)
    return v, derived, metrics


def plot_series(loaded: LoadedScenario, v, derived) -> dict:
    scn = loaded.scenario
    ids = sorted(x.id for x in scn.vehicles)
    centre = centre_path(scn)
    grid = np.linspace(0.0, centre.length, 2000)
    lane_pts = {i: np.array(lane.sample(grid)) for i, lane in lanes(scn).items()}
    col = {i: k for k, i in enumerate(ids)}
    return {
        "t": v["t_s"][:, 0],
        "lanes": lane_pts,
        "tracks": {i: np.stack([v["x_m"][:, c], v["y_m"][:, c]], 1) for i, c in col.items()},
        "targets": {i: np.stack([v["target_x_m"][:, c], v["target_y_m"][:, c]], 1)
                    for i, c in col.items()},
        "formation_error": {i: derived["formation_error"][:, c] for i, c in col.items()},
        "pf_error": {i: derived["pf_error"][:, c] for i, c in col.items()},
        "pf_distance_sum": derived["distance"].sum(axis=1),
        "broadcasts": {i: v["broadcast"][:, c] > 0.5 for i, c in col.items()},
        "turn_mask": derived["turn"],
        "title": f"{scn.run.name} (strategy {scn.outer_loop.strategy}, "
                 f"{scn.coordination.mode}, seed {scn.run.seed})",
    }


def write_run(out: Path, loaded: LoadedScenario, recorder, metrics, v, derived,
              plots: bool = True) -> None:
    recorder.write_csv(out / "timeseries.csv")
    write_status(out, metrics)
    if plots:
        from sil.plots import plot_run
        plot_run(out / "plots", plot_series(loaded, v, derived))

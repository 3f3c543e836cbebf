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


from runtime.config import LoadedScenario
from runtime.errors import ConfigError
from runtime.files import path_inside, resolved
from sil.results.metrics import estimator_desync
from sil.results.run_stats import RunStats, chunks_of_rows

MARKER = ".cpf-run"


def default_out_dir(loaded: LoadedScenario, root: Path = Path("runs")) -> Path:
    """runs/<name>-seed<N>, with -2, -3, ... appended rather than overwrite a run; always
    a directory of ``root`` (runtime/files.py ``path_inside``: resolved, it is inside)."""
    name = f"{loaded.scenario.run.name}-seed{loaded.scenario.run.seed}"
    out, n = name, 1
    while (root / out).exists() or (root / out).is_symlink():   # a link: never followed
        n += 1
        out = f"{name}-{n}"
    return path_inside(root, out, "run directory")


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
    path = resolved(out)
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


def analyse(loaded: LoadedScenario, recorder, *, mode, wall_time_s, sim_time_s,
            saturated_steps, plant_steps):
    """Metrics of an in-memory ``Recorder`` (the same chunked reductions a streaming
    ``RunWriter`` makes): returns (RunStats for the figures, metrics)."""
    n = len(loaded.scenario.vehicles)
    stats = RunStats(loaded, len(recorder.rows) // n)
    for chunk in chunks_of_rows(recorder.rows, n):
        stats.add_chunk(chunk)
    metrics = {**stats.metrics(), **estimator_desync(recorder.estimates)}
    return stats, run_metrics(loaded, metrics, mode=mode, wall_time_s=wall_time_s,
                              sim_time_s=sim_time_s, saturated_steps=saturated_steps,
                              plant_steps=plant_steps)


def run_metrics(loaded: LoadedScenario, metrics: dict, *, mode, wall_time_s, sim_time_s,
                saturated_steps, plant_steps) -> dict:
    """The run's bookkeeping numbers around the reductions of ``metrics``."""
    return {
        "sim_time_s": float(sim_time_s),
        "wall_time_s": float(wall_time_s),
        "realtime_factor": float(sim_time_s / wall_time_s) if wall_time_s > 0 else None,
        "seed": int(loaded.scenario.run.seed),
        "mode": mode,
        **metrics,
        "saturation_fraction": float(saturated_steps / plant_steps) if plant_steps else 0.0,
    }

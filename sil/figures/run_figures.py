"""The figures of one finished run (``plots/`` of its run directory): the series the
paper's Figs. 3-5 need, from the run's streamed statistics."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from autopilot.build import centre_path, lanes
from runtime.config import LoadedScenario
from sil.figures.plots import plot_run
from sil.results.run_stats import RunStats


def plot_series(loaded: LoadedScenario, stats: RunStats) -> dict:
    scn = loaded.scenario
    ids = sorted(x.id for x in scn.vehicles)
    centre = centre_path(scn)
    grid = np.linspace(0.0, centre.length, 2000)
    lane_pts = {i: np.array(lane.sample(grid)) for i, lane in lanes(scn).items()}
    p = stats.plot_columns()
    col = {i: k for k, i in enumerate(ids)}
    return {
        "t": p["t"],
        "lanes": lane_pts,
        "tracks": {i: np.stack([p["x"][:, c], p["y"][:, c]], 1) for i, c in col.items()},
        "targets": {i: np.stack([p["tx"][:, c], p["ty"][:, c]], 1) for i, c in col.items()},
        "formation_error": {i: p["formation"][:, c] for i, c in col.items()},
        "pf_error": {i: p["pf"][:, c] for i, c in col.items()},
        "pf_distance_sum": p["dist"],
        "broadcasts": {i: p["sent"][:, c] for i, c in col.items()},
        "turn_mask": p["turn"],
        "offsets": {x.id: x.lane_offset_m for x in scn.vehicles},   # snapshots in lane order
        "delta_m": scn.outer_loop.delta_m,                          # the Σ-distance floor
        "title": f"{scn.run.name} (strategy {scn.outer_loop.strategy}, "
                 f"{scn.coordination.mode}, seed {scn.run.seed})",
    }


def write_plots(out: Path, loaded: LoadedScenario, stats: RunStats) -> None:
    plot_run(out / "plots", plot_series(loaded, stats))

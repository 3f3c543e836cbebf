"""``cpf overlay``: several finished runs on one figure, as the paper's Figs. 3-4 compare
Strategy I with Strategy II (and as one compares event-triggered with continuous
communication).

Each run directory gives its scenario (``scenario.resolved.toml``: lanes, lane offsets,
delta, names) and its ``timeseries.csv``, read ``CHUNK_TICKS`` ticks at a time and reduced
by ``sil.results.run_stats.RunStats`` exactly as the run itself reduced it: the same formation and
path-following errors, decimated to at most ``PLOT_TICKS`` ticks, so memory stays bounded
for any run length.

The figure: left, the trajectories of every run on one map (NED: East horizontal, North
vertical; equal aspect; one colour and line style per run, the desired lanes grey
dashed); right, against time, (a) the fleet-mean formation error and (b) the sum of the
vehicle-to-target distances with its floor n·|δ| (Fig. 4 a and b).
"""
from __future__ import annotations

import itertools
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.errors import ConfigError
from sil.results.record import COLUMNS
from sil.results.run_stats import CHUNK_TICKS, RunStats

STYLES = ("-", "--", "-.", ":")
DPI = 100   # the figure is large; at 100 dpi a PNG of two 520 s runs is ~170 KB
STRATEGY = {1: "I", 2: "II"}


@dataclass
class RunSeries:
    """What the overlay draws of one run (arrays decimated; vehicles in sorted-id order)."""
    label: str
    ids: list
    t: np.ndarray            # (T,) [s]
    tracks: np.ndarray       # (T, n, 2) true positions, columns x North, y East [m]
    lanes: dict              # id -> (N, 2) desired path [m]
    offsets: dict            # id -> lane offset d [m] (+ = starboard)
    formation: np.ndarray    # (T, n) formation error [m]
    dist: np.ndarray         # (T,) sum of vehicle-to-target distances [m]
    delta_m: float
    duration_s: float
    metrics: dict


def _bad(run_dir, why) -> ConfigError:
    return ConfigError(f"run directory {run_dir}: {why}")


def default_label(scn, metrics: dict) -> str:
    return (f"{scn.run.name} (strategy {STRATEGY.get(scn.outer_loop.strategy, '?')}, "
            f"{scn.coordination.mode}, {metrics.get('broadcasts_total', '?')} msgs)")


def load_run(run_dir, label: str | None = None) -> RunSeries:
    """Read a completed run directory; ConfigError (one line naming the directory and
    what is wrong) for a missing, unfinished or truncated one."""
    from autopilot.build import centre_path, lanes
    from runtime.config import load_scenario

    d = Path(run_dir)
    if not d.is_dir():
        raise _bad(run_dir, "no such directory")
    for name in ("scenario.resolved.toml", "metrics.json", "timeseries.csv"):
        if not (d / name).is_file():
            raise _bad(run_dir, f"no {name} in it (not a run directory made by 'cpf run'?)")
    try:
        metrics = json.loads((d / "metrics.json").read_text())
    except ValueError:
        raise _bad(run_dir, "metrics.json is not valid JSON") from None
    status = metrics.get("status")
    if status != "completed":
        raise _bad(run_dir, f"the run did not complete (metrics.json status: {status!r})")
    loaded = load_scenario(d / "scenario.resolved.toml")
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    planned = scn.run_ticks()   # decimation only: the fixed duration's or the cap's ticks
    with tempfile.TemporaryDirectory(prefix="cpf-overlay-") as scratch:
        stats = RunStats(loaded, planned, Path(scratch))
        try:
            _feed(d / "timeseries.csv", ids, stats)
        finally:
            stats.close()
        if stats.ticks == 0:
            raise _bad(run_dir, "timeseries.csv has no complete tick")
        p = stats.plot_columns()
    centre = centre_path(scn)
    grid = np.linspace(0.0, centre.length, 2000)
    return RunSeries(
        label=label or default_label(scn, metrics), ids=ids, t=p["t"],
        tracks=np.stack([p["x"], p["y"]], axis=2),
        lanes={i: np.array(lane.sample(grid)) for i, lane in lanes(scn).items()},
        offsets={v.id: v.lane_offset_m for v in scn.vehicles},
        formation=p["formation"], dist=p["dist"], delta_m=scn.outer_loop.delta_m,
        # the actual end: a run until the path end may stop before its cap
        duration_s=float(metrics.get("sim_time_s", float(p["t"][-1]))), metrics=metrics)


def _feed(csv_path: Path, ids: list, stats: RunStats) -> None:
    """Stream timeseries.csv into ``stats`` ``CHUNK_TICKS`` whole ticks at a time."""
    n = len(ids)
    with csv_path.open() as f:
        header = f.readline().strip().split(",")
        if header != list(COLUMNS):
            raise _bad(csv_path.parent, "timeseries.csv has unexpected columns")
        while True:
            lines = list(itertools.islice(f, CHUNK_TICKS * n))
            lines = lines[:len(lines) - len(lines) % n]    # whole ticks only
            if not lines:
                return
            try:
                arr = np.loadtxt(lines, delimiter=",", ndmin=2).reshape(-1, n, len(COLUMNS))
            except ValueError as exc:
                raise _bad(csv_path.parent, f"timeseries.csv is malformed ({exc})") from None
            if not np.array_equal(arr[:, :, 1], np.broadcast_to(ids, arr.shape[:2])):
                raise _bad(csv_path.parent, "timeseries.csv rows are not whole ticks in "
                                            "vehicle-id order")
            stats.add_chunk({name: arr[:, :, k] for k, name in enumerate(COLUMNS)})


def overlay_figure(runs: list[RunSeries], title: str = "", snapshot_every_s: float = 60.0):
    """The matplotlib Figure (object API, no pyplot) of ``runs``; axes have gids 'map',
    'formation' and 'distance'. Every ``snapshot_every_s`` the map joins each run's
    vehicles in lane order (its formation at that time, in the run's colour)."""
    from matplotlib import colormaps
    from matplotlib.lines import Line2D

    from sil.figures.plots import _new_fig, _snapshot_indices, lane_order, map_axes_size, map_limits

    pts = [r.tracks.reshape(-1, 2) for r in runs] + [p for r in runs for p in r.lanes.values()]
    xlim, ylim = map_limits(np.concatenate(pts))
    w, h = map_axes_size(xlim, ylim, long_in=6.5)
    fig = _new_fig((w + 6.5, max(h, 5.0) + 1.6))
    axes = fig.subplot_mosaic([["map", "formation"], ["map", "distance"]],
                              width_ratios=[w, 5.0])
    ax_map, ax_f, ax_d = axes["map"], axes["formation"], axes["distance"]
    ax_map.set_gid("map"), ax_f.set_gid("formation"), ax_d.set_gid("distance")
    ax_d.sharex(ax_f)
    cmap = colormaps["tab10"]
    seen_lanes = set()
    for r in runs:                                         # desired lanes once per geometry
        key = tuple(np.round(np.concatenate(list(r.lanes.values()))[::50].ravel(), 1))
        if key in seen_lanes:
            continue
        seen_lanes.add(key)
        for p in r.lanes.values():
            ax_map.plot(p[:, 1], p[:, 0], "--", color="0.55", lw=0.7, zorder=1)
    floors = {}
    for k, r in enumerate(runs):
        c, ls = cmap(k % 10), STYLES[k % len(STYLES)]
        for j in range(len(r.ids)):
            p = r.tracks[:, j, :]
            ax_map.plot(p[:, 1], p[:, 0], ls, color=c, lw=1.3, zorder=2 + k, gid=f"track-{k}-{j}")
            ax_map.plot(p[0, 1], p[0, 0], "o", color=c, ms=5, mec="k", mew=0.5, zorder=5)
            ax_map.plot(p[-1, 1], p[-1, 0], "^", color=c, ms=6, mec="k", mew=0.5, zorder=5)
        order = [r.ids.index(v) for v in lane_order(r.ids, r.offsets)]
        for m, i in enumerate(_snapshot_indices(r.t, snapshot_every_s)):
            p = r.tracks[i, order, :]
            ax_map.plot(p[:, 1], p[:, 0], "-", color=c, lw=0.8, marker=".", ms=3.5,
                        zorder=6, gid=f"snapshot-{k}-{m}")
            if k == 0:
                ax_map.annotate(f"{r.t[i]:.0f} s", (p[-1, 1], p[-1, 0]), xytext=(3, 3),
                                textcoords="offset points", fontsize=7, zorder=7,
                                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none",
                                          alpha=0.7))
        ax_f.plot(r.t, r.formation.mean(axis=1), ls, color=c, lw=1.4, label=r.label,
                  gid=f"formation-{k}")
        ax_d.plot(r.t, r.dist, ls, color=c, lw=1.4, label=r.label, gid=f"distance-{k}")
        floors.setdefault(len(r.ids) * abs(r.delta_m), (len(r.ids), r.delta_m))
    from sil.figures.plots import floor_label
    for y, (n, delta) in sorted(floors.items()):
        ax_d.axhline(y, color="0.3", ls=(0, (4, 3)), lw=0.9, gid="floor", label=floor_label(n, delta))
    handles = [Line2D([], [], ls=STYLES[k % len(STYLES)], color=cmap(k % 10), lw=1.4,
                      label=r.label) for k, r in enumerate(runs)]
    handles += [Line2D([], [], ls="--", color="0.55", lw=0.7, label="desired lanes"),
                Line2D([], [], ls="-", color="0.3", lw=0.8, marker=".",
                       label=f"formation every {snapshot_every_s:g} s (lane order)"),
                Line2D([], [], ls="", marker="o", color="0.6", mec="k", label="start"),
                Line2D([], [], ls="", marker="^", color="0.6", mec="k", label="end")]
    ax_map.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08),
                  fontsize=8, ncol=1, frameon=False)
    ax_map.set_xlim(*xlim), ax_map.set_ylim(*ylim)
    ax_map.set_aspect("equal", adjustable="box")
    ax_map.set_xlabel("East y [m]"), ax_map.set_ylabel("North x [m]")
    ax_map.set_title("trajectories (horizontal plane)", fontsize=10, loc="left")
    t_end = max(max(r.duration_s, float(r.t[-1])) for r in runs)
    ax_f.set_ylabel("mean formation error [m]")
    ax_f.set_title("(a) formation error, mean over the vehicles", fontsize=10, loc="left")
    ax_d.set_ylabel("Σ vehicle–target distance [m]")
    ax_d.set_title("(b) path following: Σ vehicle–target distance", fontsize=10, loc="left")
    ax_d.set_xlabel("time [s]")
    ax_f.tick_params(labelbottom=False)
    for ax in (ax_map, ax_f, ax_d):
        ax.grid(True, lw=0.4, alpha=0.5)
    for ax in (ax_f, ax_d):
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(bottom=0.0)
    ax_f.legend(fontsize=8, loc="upper right")
    ax_d.legend(fontsize=8, loc="upper right")
    fig.suptitle(title or " vs ".join(r.label.split(" (")[0] for r in runs))
    return fig


def overlay(run_dirs, out, labels=None, title: str = "") -> str:
    """Read ``run_dirs`` and write their overlay figure to ``out`` (.png, .pdf or .svg)."""

    run_dirs = list(run_dirs)
    if len(run_dirs) < 2:
        raise ConfigError("overlay needs at least two run directories")
    if labels is not None and len(labels) != len(run_dirs):
        raise ConfigError(f"--labels: {len(labels)} label(s) for {len(run_dirs)} run "
                          "directories (give one per run, comma-separated)")
    if Path(out).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ConfigError(f"--out {out}: expected a .png, .pdf or .svg file name")
    runs = [load_run(d, None if labels is None else labels[k]) for k, d in enumerate(run_dirs)]
    from sil.figures.plots import snapshot_period
    try:
        fig = overlay_figure(runs, title, snapshot_period(max((r.t for r in runs), key=len)))
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=DPI)
        fig.clear()
        return str(out)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write the figure ({exc.strerror})") from None

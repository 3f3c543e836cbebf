"""Figures 3, 4 and 5 of Vanni, Aguiar & Pascoal for one simulation run, as PNGs.

Coordinates are NED: ``x`` is North [m], ``y`` is East [m]; maps put East on the
horizontal axis.  Time is in seconds.  Vehicle ids are ints; each vehicle gets
the same tab10 colour (by sorted-id index) in every figure.

matplotlib is imported lazily inside the functions, and only the object API
(``Figure`` + ``FigureCanvasAgg``) is used: no pyplot, no global figure state,
no interactive backend.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DPI = 120


def switching_signal(broadcasts) -> np.ndarray:
    """Paper's switching signal sigma in {0, 1}: starts at 0, flips at each broadcast.

    broadcasts: (T,) bool, True at the ticks the vehicle broadcast.
    Returns (T,) int8; sigma[k] is the value *after* any flip at tick k, so a step
    plot with ``where="post"`` toggles exactly at the broadcast instants.
    """
    b = np.asarray(broadcasts, dtype=bool)
    return (np.cumsum(b) % 2).astype(np.int8)


def _colors(ids) -> dict:
    """Vehicle id -> tab10 RGBA colour, by index among the sorted ids."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return {vid: cmap(i % 10) for i, vid in enumerate(sorted(ids))}


def _new_fig(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, out_png) -> str:
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    fig.clear()  # drop artists now; the Figure is not registered with pyplot
    return str(out)


def _spans(mask) -> list[tuple[int, int]]:
    """Contiguous True runs of a (T,) bool mask as (start, stop) index pairs, stop exclusive."""
    m = np.concatenate(([0], np.asarray(mask, dtype=np.int8), [0]))
    edges = np.flatnonzero(np.diff(m))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _snapshot_indices(t, every_s) -> np.ndarray:
    """Tick indices closest (at or after) to t0 + k*every_s, k = 1, 2, ..."""
    t = np.asarray(t, dtype=float)
    if t.size == 0 or not every_s or every_s <= 0:
        return np.empty(0, dtype=int)
    times = np.arange(t[0] + every_s, t[-1] + 1e-9, every_s)
    return np.unique(np.clip(np.searchsorted(t, times), 0, t.size - 1))


SNAPSHOT_PERIODS_S = (60.0, 120.0, 300.0, 600.0, 1200.0, 1800.0, 3600.0)
MAX_SNAPSHOTS = 12


def snapshot_period(t) -> float:
    """The paper's 60 s between formation snapshots, or the first longer period of
    SNAPSHOT_PERIODS_S (then whole hours) that keeps a long run at MAX_SNAPSHOTS or
    fewer, so a figure stays readable and its size bounded."""
    t = np.asarray(t, dtype=float)
    span = float(t[-1] - t[0]) if t.size else 0.0
    for period in SNAPSHOT_PERIODS_S:
        if span / period <= MAX_SNAPSHOTS:
            return period
    return 3600.0 * np.ceil(span / MAX_SNAPSHOTS / 3600.0)


MAX_MAP_RATIO = 2.5   # a map's long side is at most this many times its short side


def map_limits(points, max_ratio=MAX_MAP_RATIO, pad=0.04):
    """Equal-aspect map limits ((east_lo, east_hi), (north_lo, north_hi)) [m] around
    ``points`` ((N, 2) columns x North, y East), the short side widened about its centre
    so that long / short <= ``max_ratio``: a straight path stays a readable strip with
    room across it instead of a sliver."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        return (-1.0, 1.0), (-1.0, 1.0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    span = np.maximum(hi - lo, 1.0) * (1.0 + 2.0 * pad)
    span = np.maximum(span, span.max() / max_ratio)
    mid = (lo + hi) / 2.0
    (n0, e0), (n1, e1) = mid - span / 2.0, mid + span / 2.0
    return (float(e0), float(e1)), (float(n0), float(n1))


def map_axes_size(xlim, ylim, long_in=7.0):
    """(width, height) [in] of an axes box that shows ``xlim`` x ``ylim`` at equal aspect,
    its long side ``long_in``."""
    a = (xlim[1] - xlim[0]) / (ylim[1] - ylim[0])
    return (long_in, long_in / a) if a >= 1.0 else (long_in * a, long_in)


def lane_order(ids, offsets=None) -> list:
    """``ids`` sorted across the formation: by lane offset (port to starboard), then id;
    by id alone without ``offsets``."""
    if not offsets:
        return sorted(ids)
    return sorted(ids, key=lambda v: (offsets.get(v, 0.0), v))


def _fig_trajectories(lanes, tracks, targets, t, title, snapshot_every_s, offsets=None):
    from matplotlib.lines import Line2D

    ids = sorted(set(lanes) | set(tracks) | set(targets))
    col = _colors(ids)
    pts_all = [np.asarray(d[v], dtype=float).reshape(-1, 2)
               for d in (lanes, tracks, targets) for v in d]
    xlim, ylim = map_limits(np.concatenate(pts_all) if pts_all else np.empty((0, 2)))
    w, h = map_axes_size(xlim, ylim)
    fig = _new_fig((max(w + 2.4, 6.4), h + 0.9))   # + legend column, labels and title
    ax = fig.add_subplot()
    for vid in ids:
        c = col[vid]
        if vid in lanes:
            p = np.asarray(lanes[vid], dtype=float)
            ax.plot(p[:, 1], p[:, 0], "--", color=c, lw=0.8, alpha=0.45)
        if vid in targets:
            p = np.asarray(targets[vid], dtype=float)
            ax.plot(p[:, 1], p[:, 0], ":", color=c, lw=1.0, alpha=0.55)
        if vid in tracks and len(tracks[vid]):
            p = np.asarray(tracks[vid], dtype=float)
            ax.plot(p[:, 1], p[:, 0], "-", color=c, lw=1.6, label=f"vehicle {vid}")
            ax.plot(p[0, 1], p[0, 0], "o", color=c, ms=7, mec="k", mew=0.6)
            ax.plot(p[-1, 1], p[-1, 0], "^", color=c, ms=8, mec="k", mew=0.6)
    t = np.asarray(t, dtype=float)
    tids = lane_order([v for v in ids if v in tracks and len(tracks[v])], offsets)
    for n, k in enumerate(_snapshot_indices(t, snapshot_every_s)):
        pts = np.array([np.asarray(tracks[v])[min(k, len(tracks[v]) - 1)] for v in tids])
        if len(pts) == 0:
            break
        ax.plot(pts[:, 1], pts[:, 0], "-", color="k", lw=0.6, marker=".", ms=4, zorder=3,
                gid=f"snapshot-{n}")
        ax.annotate(f"{t[k]:.0f} s", (pts[-1, 1], pts[-1, 0]), xytext=(3, 3),
                    textcoords="offset points", fontsize=7, gid=f"snapshot-label-{n}",
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
    handles, _ = ax.get_legend_handles_labels()
    grey = "0.4"
    handles += [Line2D([], [], ls="--", color=grey, lw=0.8, label="desired path"),
                Line2D([], [], ls=":", color=grey, lw=1.0, label="virtual target"),
                Line2D([], [], ls="-", color="k", lw=0.6, marker=".", label="formation snapshot"),
                Line2D([], [], ls="", marker="o", color=grey, mec="k", label="start"),
                Line2D([], [], ls="", marker="^", color=grey, mec="k", label="end")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("East y [m]")
    ax.set_ylabel("North x [m]")
    ax.grid(True, lw=0.4, alpha=0.5)
    fig.suptitle(title or "Trajectories (horizontal plane)")
    return fig


def plot_trajectories(out_png, lanes, tracks, targets, t, title="", snapshot_every_s=60.0,
                      offsets=None):
    """Fig. 3: trajectories in the horizontal plane; writes ``out_png``, returns its path.

    lanes:   dict[int, (N,2)] desired path per vehicle, columns (x North, y East) [m] (thin dashed).
    tracks:  dict[int, (T,2)] true positions per control tick [m] (solid; start o, end ^).
    targets: dict[int, (T,2)] virtual-target positions p_d(gamma) per tick [m] (faint dotted).
    t:       (T,) time [s] shared by all tracks.
    snapshot_every_s: period [s] of the black formation-snapshot lines, each labelled
        with its time at the starboard-most vehicle.
    offsets: dict[int, float] lane offset d [m] per vehicle (+ = starboard of the centre
        lane): snapshots join the vehicles in lane order, so an aligned formation draws a
        straight line (sorted-id order without it).
    The map has equal aspect; its short side is widened to >= 1/MAX_MAP_RATIO of the long
    one and the figure takes the map's shape.
    """
    fig = _fig_trajectories(lanes, tracks, targets, t, title, snapshot_every_s, offsets)
    return _save(fig, out_png)


def floor_label(n, delta_m) -> str:
    """Legend text of the Σ-distance floor n·|δ| (each vehicle rides |δ| from its target)."""
    return f"floor n·|δ| = {n}·{abs(delta_m):g} = {n * abs(delta_m):g} m"


def _fig_errors(t, formation_error, pf_error, pf_distance_sum, title, delta_m=None):
    t = np.asarray(t, dtype=float)
    col = _colors(set(formation_error) | set(pf_error))
    fig = _new_fig((9.0, 6.0))
    ax_a, ax_b = fig.subplots(2, 1, sharex=True)
    for vid in sorted(formation_error):
        ax_a.plot(t, formation_error[vid], color=col[vid], lw=1.2, label=f"vehicle {vid}")
    ax_a.set_ylabel("formation error [m]")
    ax_a.set_title("(a) formation error", fontsize=10, loc="left")
    ax_b.plot(t, pf_distance_sum, color="k", lw=2.2, label="Σ vehicle–target distance")
    if delta_m is not None and pf_error:
        ax_b.axhline(len(pf_error) * abs(delta_m), color="0.3", ls="--", lw=1.0, gid="floor",
                     label=floor_label(len(pf_error), delta_m))
    for vid in sorted(pf_error):
        ax_b.plot(t, pf_error[vid], color=col[vid], lw=0.9, label=f"vehicle {vid} ‖e−δ‖")
    ax_b.set_ylabel("path-following error [m]")
    ax_b.set_title("(b) path-following error", fontsize=10, loc="left")
    ax_b.set_xlabel("time [s]")
    for ax in (ax_a, ax_b):
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.set_ylim(bottom=0.0)
        if t.size:
            ax.set_xlim(t[0], t[-1])
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.suptitle(title or "Formation and path-following errors")
    return fig


def plot_errors(out_png, t, formation_error, pf_error, pf_distance_sum, title="",
                delta_m=None):
    """Fig. 4: errors vs time, two stacked axes sharing time; writes ``out_png``, returns its path.

    t:               (T,) time [s].
    formation_error: dict[int, (T,)] formation (coordination) error per vehicle [m]   -> top (a).
    pf_error:        dict[int, (T,)] per-vehicle path-following error ||e - delta|| [m] -> bottom (b), thin.
    pf_distance_sum: (T,) sum over vehicles of vehicle-to-virtual-target distance [m]  -> bottom (b), thick.
    delta_m:         the outer loop's delta [m] (eq. 4; < 0): each vehicle converges to |delta|
                     from its target, so the sum cannot go below n*|delta|, drawn dashed.
    """
    return _save(_fig_errors(t, formation_error, pf_error, pf_distance_sum, title, delta_m),
                 out_png)


def _fig_communication(t, broadcasts, turn_mask, title):
    t = np.asarray(t, dtype=float)
    ids = sorted(broadcasts)
    col = _colors(ids)
    spans = _spans(turn_mask) if turn_mask is not None and t.size else []
    fig = _new_fig((9.0, 1.2 + 1.3 * max(len(ids), 1)))
    axes = np.atleast_1d(fig.subplots(max(len(ids), 1), 1, sharex=True, squeeze=False)[:, 0])
    for i, (ax, vid) in enumerate(zip(axes, ids)):
        b = np.asarray(broadcasts[vid], dtype=bool)
        for j, (s, e) in enumerate(spans):
            ax.axvspan(t[s], t[min(e, t.size - 1)], color="0.88", lw=0,
                       label="turn" if (i == 0 and j == 0) else None)
        ax.step(t, switching_signal(b), where="post", color=col[vid], lw=1.0,
                label="σ (vehicle colour)", gid=f"sigma-{vid}")
        ax.vlines(t[b], 1.12, 1.38, color="k", lw=0.8, label="broadcast event",
                  gid=f"events-{vid}")
        n = int(b.sum())
        ax.set_title(f"vehicle {vid}: {n} broadcast{'' if n == 1 else 's'}", fontsize=9, loc="left")
        ax.set_ylim(-0.15, 1.5)
        ax.set_yticks([0, 1])
        ax.set_ylabel("σ")
    if ids:
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    if t.size:
        axes[-1].set_xlim(t[0], t[-1])
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "Communication (switching signal σ per vehicle)")
    return fig


def plot_communication(out_png, t, broadcasts, turn_mask, title=""):
    """Fig. 5: communication signal per vehicle; writes ``out_png``, returns its path.

    t:          (T,) time [s].
    broadcasts: dict[int, (T,) bool] True at the ticks a vehicle broadcast (all events drawn).
    turn_mask:  (T,) bool, True while the centre-lane target is on a curved segment
                (shaded light grey on every axis, "turn" in the legend once).
    Each vehicle gets one axis with sigma in {0,1} (step in the vehicle's colour, toggles
    at each broadcast), a short black tick per broadcast above it and "vehicle k: n
    broadcasts" as axis title.
    """
    return _save(_fig_communication(t, broadcasts, turn_mask, title), out_png)


def plot_run(out_dir, series):
    """Write trajectories.png, errors.png, communication.png into ``out_dir`` (created).

    series: dict with keys 't', 'lanes', 'tracks', 'targets', 'formation_error',
    'pf_error', 'pf_distance_sum', 'broadcasts', 'turn_mask', and optional 'title',
    'offsets' (lane offset per vehicle [m]) and 'delta_m' (units as in the individual
    functions).  Returns the list of written paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s, title = series, series.get("title", "") or ""
    sub = (lambda name: f"{title} — {name}") if title else (lambda name: "")
    return [
        plot_trajectories(out / "trajectories.png", s["lanes"], s["tracks"], s["targets"],
                          s["t"], title=sub("trajectories"), offsets=s.get("offsets"),
                          snapshot_every_s=snapshot_period(s["t"])),
        plot_errors(out / "errors.png", s["t"], s["formation_error"], s["pf_error"],
                    s["pf_distance_sum"], title=sub("errors"), delta_m=s.get("delta_m")),
        plot_communication(out / "communication.png", s["t"], s["broadcasts"],
                           s["turn_mask"], title=sub("communication")),
    ]

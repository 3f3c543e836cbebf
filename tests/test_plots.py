"""Tests for sil.figures.plots (Figures 3-5 as PNGs)."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sil.figures import plots

PNG_SIG = b"\x89PNG\r\n\x1a\n"
L_STRAIGHT, RADIUS = 300.0, 100.0


def _lane(s, d):
    """Straight North, right-hand semicircle, straight South; lateral offset d [m] (+ = right)."""
    s = np.asarray(s, dtype=float)
    arc = np.pi * RADIUS
    x, y = np.empty_like(s), np.empty_like(s)
    a = s <= L_STRAIGHT
    x[a], y[a] = s[a], d
    b = (s > L_STRAIGHT) & (s <= L_STRAIGHT + arc)
    phi = (s[b] - L_STRAIGHT) / RADIUS
    x[b] = L_STRAIGHT + (RADIUS - d) * np.sin(phi)
    y[b] = RADIUS - (RADIUS - d) * np.cos(phi)
    c = s > L_STRAIGHT + arc
    x[c], y[c] = L_STRAIGHT - (s[c] - L_STRAIGHT - arc), 2 * RADIUS - d
    return np.column_stack([x, y]), b


def synthetic_run(T=500, dt=1.0, speed=1.5, seed=0, offsets=None):
    """A plausible 3-vehicle run; vehicle 3 never broadcasts. ``offsets``: lane offset
    per id (default -25, 0, 25 m, i.e. id order is lane order)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    offsets = offsets or {1: -25.0, 2: 0.0, 3: 25.0}
    s_lane = np.linspace(0.0, 2 * L_STRAIGHT + np.pi * RADIUS, 3000)
    lanes, tracks, targets, ferr, pferr, bc = {}, {}, {}, {}, {}, {}
    s_c = speed * t
    _, turn = _lane(s_c, 0.0)
    for i, (vid, d) in enumerate(offsets.items()):
        lanes[vid] = _lane(s_lane, d)[0]
        lag = (i - 1) * 15.0 * np.exp(-t / (0.15 * t[-1] + 1e-9))
        targets[vid] = _lane(s_c + lag, d)[0]
        err0 = np.array([-10.0 + 8 * i, 12.0 - 6 * i])
        decay = np.exp(-t / (0.1 * t[-1] + 1e-9))[:, None]
        tracks[vid] = targets[vid] + err0 * decay + rng.normal(0, 0.3, (T, 2))
        ferr[vid] = np.abs(lag) + 0.5 * turn * rng.random(T)
        pferr[vid] = np.linalg.norm(tracks[vid] - targets[vid], axis=1)
        p = 0.0 if vid == 3 else np.where(turn, 0.08, 0.01)
        bc[vid] = rng.random(T) < p
    return {
        "t": t, "lanes": lanes, "tracks": tracks, "targets": targets,
        "formation_error": ferr, "pf_error": pferr,
        "pf_distance_sum": sum(pferr.values()), "broadcasts": bc,
        "turn_mask": turn, "title": "synthetic run", "offsets": dict(offsets),
        "delta_m": -3.0,
    }


@pytest.fixture(scope="module")
def run():
    return synthetic_run()


def _is_png(path):
    p = Path(path)
    return p.is_file() and p.stat().st_size > 1000 and p.read_bytes()[:8] == PNG_SIG


def test_switching_signal_toggles_at_each_broadcast():
    b = np.zeros(10, dtype=bool)
    b[[0, 3, 4, 8]] = True
    np.testing.assert_array_equal(plots.switching_signal(b), [1, 1, 1, 0, 1, 1, 1, 1, 0, 0])
    b = np.zeros(6, dtype=bool)
    b[[2, 5]] = True
    sig = plots.switching_signal(b)
    assert sig[0] == 0
    assert np.array_equal(np.flatnonzero(np.diff(np.concatenate(([0], sig)))), [2, 5])
    assert not plots.switching_signal(np.zeros(5, dtype=bool)).any()


def test_plot_trajectories(tmp_path, run):
    out = plots.plot_trajectories(tmp_path / "a" / "traj.png", run["lanes"], run["tracks"],
                                  run["targets"], run["t"], title="x", snapshot_every_s=10.0)
    assert _is_png(out)


def test_plot_errors(tmp_path, run):
    out = plots.plot_errors(tmp_path / "err.png", run["t"], run["formation_error"],
                            run["pf_error"], run["pf_distance_sum"])
    assert _is_png(out)


def test_plot_communication_with_silent_vehicle(tmp_path, run):
    assert not run["broadcasts"][3].any()
    out = plots.plot_communication(tmp_path / "comm.png", run["t"], run["broadcasts"],
                                   run["turn_mask"])
    assert _is_png(out)


def test_communication_axes_content(run):
    fig = plots._fig_communication(run["t"], run["broadcasts"], run["turn_mask"], "")
    fig.canvas.draw()
    axes = [ax for ax in fig.axes if ax.get_title(loc="left")]
    assert len(axes) == 3
    for ax, vid in zip(axes, sorted(run["broadcasts"])):
        b = run["broadcasts"][vid]
        k = int(b.sum())
        assert ax.get_title(loc="left") == f"vehicle {vid}: {k} broadcasts"
        (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == f"sigma-{vid}"]
        y = np.asarray(line.get_ydata())
        flips = np.flatnonzero(np.diff(np.concatenate(([0], y))))
        np.testing.assert_array_equal(flips, np.flatnonzero(b))  # toggles exactly k times
        assert flips.size == k
    labels = [h.get_label() for ax in axes for h in ax.get_legend_handles_labels()[0]]
    assert labels.count("turn") == 1


def test_plot_run_writes_exactly_three(tmp_path, run):
    out_dir = tmp_path / "figs"
    paths = plots.plot_run(out_dir, run)
    assert sorted(Path(p).name for p in paths) == ["communication.png", "errors.png",
                                                   "trajectories.png"]
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(Path(p).name for p in paths)
    assert all(_is_png(p) for p in paths)


def test_import_does_not_load_matplotlib():
    code = "import sys, sil.figures.plots; assert 'matplotlib' not in sys.modules"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


# --- what a printed figure needs -------------------------------------

def _snapshots(fig):
    ax = fig.axes[0]
    lines = sorted((ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("snapshot-")),
                   key=lambda ln: int(ln.get_gid().split("-")[1]))
    labels = [a for a in ax.texts if (a.get_gid() or "").startswith("snapshot-label-")]
    return lines, labels


def test_snapshots_join_vehicles_in_lane_order_and_are_all_labelled():
    """Ids not in lane order (2 is port, 3 centre, 1 starboard): once the fleet is aligned,
    each snapshot is a straight segment (polyline length = end-to-end distance), which
    joining by id would not be (it doubles back across the centre vehicle)."""
    offsets = {1: 25.0, 2: -25.0, 3: 0.0}
    run = synthetic_run(offsets=offsets)
    fig = plots._fig_trajectories(run["lanes"], run["tracks"], run["targets"], run["t"], "",
                                  60.0, offsets=offsets)
    lines, labels = _snapshots(fig)
    k_snap = plots._snapshot_indices(run["t"], 60.0)
    assert len(lines) == len(k_snap) >= 8
    assert len(labels) == len(lines)                       # every snapshot has its time
    for line, label, k in zip(lines, labels, k_snap):
        east = np.asarray(line.get_xdata())
        np.testing.assert_allclose(east, [run["tracks"][v][k, 1] for v in (2, 3, 1)])
        assert label.get_text() == f"{run['t'][k]:.0f} s"
    late = [ln for ln, k in zip(lines, k_snap) if run["t"][k] > 200]   # converged by then
    for line in late:
        p = np.column_stack([line.get_xdata(), line.get_ydata()])
        length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
        assert length < 1.02 * np.linalg.norm(p[-1] - p[0])
    by_id = plots._fig_trajectories(run["lanes"], run["tracks"], run["targets"], run["t"],
                                    "", 60.0)   # without offsets: id order, zig-zags
    p = np.column_stack([_snapshots(by_id)[0][-1].get_xdata(), _snapshots(by_id)[0][-1].get_ydata()])
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).sum() > 1.5 * np.linalg.norm(p[-1] - p[0])


def test_distance_floor_line_at_n_times_delta():
    run = synthetic_run()
    fig = plots._fig_errors(run["t"], run["formation_error"], run["pf_error"],
                            run["pf_distance_sum"], "", delta_m=-3.0)
    ax_b = fig.axes[1]
    (floor,) = [ln for ln in ax_b.get_lines() if ln.get_gid() == "floor"]
    np.testing.assert_allclose(floor.get_ydata(), 3 * 3.0)
    assert floor.get_linestyle() == "--"
    assert "n·|δ|" in floor.get_label() and "9 m" in floor.get_label()
    assert floor.get_label() in ax_b.get_legend_handles_labels()[1]
    fig = plots._fig_errors(run["t"], run["formation_error"], run["pf_error"],
                            run["pf_distance_sum"], "")
    assert not [ln for ln in fig.axes[1].get_lines() if ln.get_gid() == "floor"]


def test_error_axes_cover_the_whole_run():
    run = synthetic_run()
    fig = plots._fig_errors(run["t"], run["formation_error"], run["pf_error"],
                            run["pf_distance_sum"], "", delta_m=-3.0)
    for ax in fig.axes[:2]:
        lo, hi = ax.get_xlim()
        assert lo <= run["t"][0] and hi >= run["t"][-1]


def test_links_time_axis_spans_the_run_duration(tmp_path, monkeypatch):
    """Messages stop at 390 s of a 520 s run: the axis still reaches 520 s."""
    from sil.figures import plot_links as pl

    ledger = [{"src": s, "dst": d, "seq": k, "kind": 0, "t_send": t, "t_due": t,
               "t_deliver": t + 0.1, "fate": "delivered"}
              for k, t in enumerate((0.5, 40.0, 210.0, 390.0)) for s, d in ((1, 2), (2, 1))]
    seen = {}
    orig = pl._save
    monkeypatch.setattr(pl, "_save", lambda fig, out: seen.setdefault("xlim", fig.axes[0].get_xlim())
                        and orig(fig, out))
    assert _is_png(pl.plot_links(tmp_path / "links.png", ledger, duration_s=520.0))
    lo, hi = seen["xlim"]
    assert lo <= 0.0 and hi >= 520.0


def test_sigma_and_broadcast_events_have_distinct_colours_and_legend():
    from matplotlib.colors import to_rgba

    run = synthetic_run()
    fig = plots._fig_communication(run["t"], run["broadcasts"], run["turn_mask"], "")
    for vid in (1, 2):
        ax = [a for a in fig.axes if a.get_title(loc="left").startswith(f"vehicle {vid}:")][0]
        (sigma,) = [ln for ln in ax.get_lines() if ln.get_gid() == f"sigma-{vid}"]
        (events,) = [c for c in ax.collections if c.get_gid() == f"events-{vid}"]
        ev_rgba = tuple(np.asarray(events.get_color()).reshape(-1, 4)[0])
        assert not np.allclose(to_rgba(sigma.get_color()), ev_rgba)
    labels = fig.axes[0].get_legend().get_texts()
    text = [t.get_text() for t in labels]
    assert any(x.startswith("σ") for x in text) and any("broadcast" in x for x in text)


def _line_run(length=650.0, T=520):
    """A straight North path: three lanes 10 m apart, 650 m long."""
    t = np.arange(T, dtype=float)
    s = np.linspace(0.0, length, T)
    offs = {1: 0.0, 2: 10.0, 3: -10.0}
    lanes = {v: np.column_stack([np.linspace(0, length, 50), np.full(50, d)]) for v, d in offs.items()}
    tracks = {v: np.column_stack([s, np.full(T, d)]) for v, d in offs.items()}
    return lanes, tracks, tracks, t, offs


def test_straight_path_map_is_not_a_sliver():
    lanes, tracks, targets, t, offs = _line_run()
    fig = plots._fig_trajectories(lanes, tracks, targets, t, "", 60.0, offsets=offs)
    fig.canvas.draw()
    ax = fig.axes[0]
    (e0, e1), (n0, n1) = ax.get_xlim(), ax.get_ylim()
    assert ax.get_aspect() == 1.0                                   # still to scale
    assert (n1 - n0) / (e1 - e0) <= plots.MAX_MAP_RATIO + 1e-9      # room across the path
    assert n0 <= 0.0 and n1 >= 650.0 and e0 <= -10.0 and e1 >= 10.0
    box = ax.get_window_extent()
    assert box.width / box.height >= 1.0 / plots.MAX_MAP_RATIO - 0.02
    assert box.width >= 0.25 * fig.bbox.width


def test_lawnmower_map_keeps_its_own_extent():
    run = synthetic_run()
    fig = plots._fig_trajectories(run["lanes"], run["tracks"], run["targets"], run["t"], "", 60.0)
    ax = fig.axes[0]
    (e0, e1), (n0, n1) = ax.get_xlim(), ax.get_ylim()
    pts = np.concatenate(list(run["tracks"].values()) + list(run["lanes"].values()))
    assert e0 <= pts[:, 1].min() and e1 >= pts[:, 1].max()
    assert n0 <= pts[:, 0].min() and n1 >= pts[:, 0].max()
    assert (e1 - e0) < 1.2 * np.ptp(pts[:, 1]) and (n1 - n0) < 1.2 * np.ptp(pts[:, 0])


def test_long_runs_keep_a_bounded_number_of_snapshots():
    from sil.figures.plots import MAX_SNAPSHOTS, snapshot_period
    assert snapshot_period(np.arange(0, 520, 0.1)) == 60.0          # the paper's figures
    for span in (1000.0, 1e4, 1e5, 1e6):
        period = snapshot_period(np.array([0.0, span]))
        assert span / period <= MAX_SNAPSHOTS and period >= 60.0

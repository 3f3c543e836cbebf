"""Metrics and plot series of a run, accumulated tick chunk by tick chunk (bounded memory).

The definitions are those of ``sil/results/metrics.py``; this module only changes *when* they
are computed: each chunk of ``CHUNK_TICKS`` ticks is reduced to running sums, a few
per-tick scalars for the "final" window (the last 10 % of the run, whose start is known
only at the end) and a decimated copy for the figures. The per-tick scalars go to a
file when a directory is given, so memory does not grow with run length. Every mode
feeds the same chunks (in-process live, the multi-process modes from the merged rows),
so the numbers are equal whichever way a run went.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from autopilot.build import centre_path
from autopilot.core.coordination import normalized_laplacian
from sil.results.metrics import ScratchArray, centre_samples, derived_series
from sil.results.record import COLUMNS

CHUNK_TICKS = 1000
PLOT_TICKS = 10_000        # figures keep at most about this many ticks (decimated beyond)
FINAL = ("formation", "pf", "xi", "vc")   # per-tick scalars of the final window


class RunStats:
    """Feed ``add_chunk`` with by-vehicle column arrays of whole ticks; ``metrics()`` at
    the end. ``planned_ticks`` sets the figures' decimation (1 for runs up to PLOT_TICKS)."""

    def __init__(self, loaded, planned_ticks: int, scratch: Path | None = None):
        scn = loaded.scenario
        self.ids = sorted(v.id for v in scn.vehicles)
        self.offsets = {x.id: x.lane_offset_m for x in scn.vehicles}
        self.centre = centre_path(scn)
        self.samples = centre_samples(self.centre)
        self.delta, self.edges = scn.outer_loop.delta_m, [tuple(e) for e in scn.topology.edges]
        self.lap = normalized_laplacian(self.ids, self.edges)
        self.current = scn.environment.current_mps
        self.dt = 1.0 / scn.run.control_rate_hz
        self.stride = max(1, math.ceil(planned_ticks / PLOT_TICKS))
        self.final = ScratchArray(None if scratch is None else scratch / "final.f64", len(FINAL))
        n = len(self.ids)
        self.ticks = 0
        self.sum_f2 = self.sum_dist2 = 0.0
        self.sent = np.zeros(n, dtype=np.int64)
        self.first_60 = 0
        self.turn = {"turn": [0, 0], "straight": [0, 0]}   # [ticks, fleet broadcasts]
        self.plot: dict[str, list[np.ndarray]] = {}

    def add_chunk(self, v: dict[str, np.ndarray]) -> None:
        """``v``: column name -> (C, n) array of C whole ticks, vehicles in id order."""
        d = derived_series(v, self.ids, self.offsets, self.centre, self.delta, self.edges,
                           samples=self.samples, laplacian=self.lap)
        f, t = d["formation_error"], v["t_s"][:, 0]
        self.ticks += len(t)
        self.sum_f2 += float(np.sum(f ** 2))
        self.sum_dist2 += float(np.sum(d["distance"].sum(axis=1) ** 2))
        sent = v["broadcast"] > 0.5
        self.sent += sent.sum(axis=0)
        fleet_sent = sent.sum(axis=1)
        after = t >= 60.0
        self.first_60 += int(fleet_sent[~after].sum())
        for name, mask in (("turn", d["turn"] & after), ("straight", ~d["turn"] & after)):
            self.turn[name][0] += int(mask.sum())
            self.turn[name][1] += int(fleet_sent[mask].sum())
        vc_err = np.hypot(v["vc_hat_x_mps"] - self.current[0], v["vc_hat_y_mps"] - self.current[1])
        self.final.append(np.stack([f.mean(axis=1), d["pf_error"].mean(axis=1),
                                    np.abs(d["xi"]).max(axis=1), vc_err.mean(axis=1)], axis=1))
        self._keep_for_plots(v, d, sent)

    def _keep_for_plots(self, v, d, sent) -> None:
        """Every ``stride``-th tick; a broadcast anywhere in a stride shows on its tick."""
        k0 = self.ticks - len(sent)
        pick = np.flatnonzero((np.arange(k0, self.ticks) % self.stride) == 0)
        if self.stride > 1:   # window "any" so no broadcast is lost from the figure
            head = sent[:pick[0]] if len(pick) else sent
            if head.any() and self.plot.get("sent"):
                self.plot["sent"][-1][-1] |= head.any(axis=0)   # the previous chunk's window
            sent = np.logical_or.reduceat(sent, pick, axis=0) if len(pick) else sent[:0]
        else:
            sent = sent[pick]
        cols = {"t": v["t_s"][pick, 0], "x": v["x_m"][pick], "y": v["y_m"][pick],
                "tx": v["target_x_m"][pick], "ty": v["target_y_m"][pick],
                "formation": d["formation_error"][pick], "pf": d["pf_error"][pick],
                "dist": d["distance"][pick].sum(axis=1), "sent": sent, "turn": d["turn"][pick]}
        for k, a in cols.items():
            self.plot.setdefault(k, []).append(a)

    def plot_columns(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(a) for k, a in self.plot.items()}

    def metrics(self) -> dict:
        """The numbers of ``sil.results.metrics.compute_metrics`` over every tick added."""
        T, n = self.ticks, len(self.ids)
        if T == 0:
            raise ValueError("no ticks recorded")
        last = self.final.rows(T - max(1, T // 10)).mean(axis=0)

        def rate(name):
            ticks, sent = self.turn[name]
            return float(sent / (ticks * self.dt)) if ticks else 0.0

        return {
            "formation_error_rms_m": math.sqrt(self.sum_f2 / (T * n)),
            "formation_error_final_m": float(last[0]),
            "pf_error_final_m": float(last[1]),
            "pf_distance_sum_rms_m": math.sqrt(self.sum_dist2 / T),
            "coordination_error_final": float(last[2]),
            "current_error_final_mps": float(last[3]),
            "broadcasts_total": int(self.sent.sum()),
            "broadcasts": {str(i): int(self.sent[k]) for k, i in enumerate(self.ids)},
            "broadcasts_first_60s": self.first_60,
            "broadcast_rate_turn_hz": rate("turn"),
            "broadcast_rate_straight_hz": rate("straight"),
        }

    def close(self) -> None:
        self.final.close()


def chunks_of_rows(rows, n: int, chunk_ticks: int = CHUNK_TICKS):
    """By-vehicle column dicts of ``chunk_ticks`` whole ticks from long rows in tick
    order, vehicles in id order within a tick (``Recorder.rows``)."""
    step = chunk_ticks * n
    for a in range(0, len(rows) - len(rows) % n, step):
        arr = np.asarray(rows[a:a + step], dtype=float).reshape(-1, n, len(COLUMNS))
        yield {name: arr[:, :, k] for k, name in enumerate(COLUMNS)}

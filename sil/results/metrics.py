"""Summary numbers of a run (``metrics.json``), from ground truth and the time series.

Definitions (paper Sec. 6; docs/metrics.md):
- formation error e_f,i: distance of vehicle i from its place in a formation that
  moves with the fleet's centroid c. The formation is the line of lane offsets
  across the centre lane: place_i = c + (d_i - mean d) n(gamma*), with gamma* the
  centre-lane point nearest to c (searched within +-60 m of the fleet's mean gamma,
  so a parallel leg is never picked).
- path-following error ||e - delta||, e = R(psi)'(p - p_d(gamma)) from the true pose.
- coordination error max_i |xi_i|, xi = L gamma (eq. 12).
- "final" numbers: mean over the last 10 % of the run.
The run-level reductions (sums, the final window, broadcast counts) are in
``sil/results/run_stats.py``, chunk by chunk; the estimator desync is here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from autopilot.core.coordination import normalized_laplacian
from autopilot.core.paths import CompositePath

SAMPLE_STEP_M = 0.25
WINDOW_M = 60.0


def centre_samples(centre: CompositePath, margin: float = 200.0):
    g = np.arange(-margin, centre.length + margin, SAMPLE_STEP_M)
    pts = np.array([centre.at(v) for v in g])
    return g, pts  # pts columns: x, y, tx, ty, kappa


def nearest_centre_point(centroid: np.ndarray, gamma_mean: np.ndarray, g: np.ndarray,
                         pts: np.ndarray) -> np.ndarray:
    """Index into the samples of the centre-lane point nearest to each centroid."""
    half = int(WINDOW_M / SAMPLE_STEP_M)
    start = np.clip(np.searchsorted(g, gamma_mean) - half, 0, len(g) - 2 * half - 1)
    idx = start[:, None] + np.arange(2 * half + 1)[None, :]
    d2 = (pts[idx, 0] - centroid[:, :1]) ** 2 + (pts[idx, 1] - centroid[:, 1:2]) ** 2
    return idx[np.arange(len(idx)), np.argmin(d2, axis=1)]


def derived_series(v: dict[str, np.ndarray], ids, offsets, centre, delta, edges,
                   samples=None, laplacian=None):
    """Per-tick arrays (T,) or (T, n) the metrics and the plots are made of.

    ``v`` maps column names to arrays of shape (T, n): one column per vehicle in ``ids``.
    ``samples`` (``centre_samples(centre)``) and ``laplacian`` may be passed precomputed
    (sil/results/run_stats.py calls this once per chunk of ticks).
    """
    px, py, psi = v["x_m"], v["y_m"], v["psi_rad"]
    d = np.asarray([offsets[i] for i in ids], dtype=float)
    g, pts = centre_samples(centre) if samples is None else samples
    centroid = np.stack([px.mean(axis=1), py.mean(axis=1)], axis=1)
    k = nearest_centre_point(centroid, v["gamma"].mean(axis=1), g, pts)
    nx, ny = -pts[k, 3], pts[k, 2]           # n = t turned +90 deg (to starboard)
    place_x = centroid[:, :1] + (d - d.mean())[None, :] * nx[:, None]
    place_y = centroid[:, 1:2] + (d - d.mean())[None, :] * ny[:, None]
    formation = np.hypot(px - place_x, py - place_y)
    dx, dy = px - v["target_x_m"], py - v["target_y_m"]
    ex = np.cos(psi) * dx + np.sin(psi) * dy
    ey = -np.sin(psi) * dx + np.cos(psi) * dy
    pf_error = np.hypot(ex - delta, ey)
    distance = np.hypot(dx, dy)
    lap = normalized_laplacian(ids, [tuple(e) for e in edges]) if laplacian is None else laplacian
    xi = v["gamma"] @ lap.T
    gamma_mean = v["gamma"].mean(axis=1)
    turn = np.array([centre.curvature(x) != 0.0 for x in gamma_mean])
    return {"formation_error": formation, "pf_error": pf_error, "distance": distance,
            "xi": xi, "turn": turn}


def estimator_desync(estimates) -> dict:
    """``estimator_desync_max`` and its 99th percentile over link-ticks (see below)."""
    stats = DesyncStats()
    stats.add(estimates)
    return stats.result()


def order_statistic(values: np.ndarray, k: int, bins: int = 4096) -> float:
    """The k-th smallest (0-based) of ``values`` (a possibly disk-backed array), reading
    it in slices (histogram refinement), so memory stays bounded for any length."""
    step = 1 << 20

    def inside(lo, hi):   # slices of the values in [lo, hi]
        for a in range(0, len(values), step):
            v = np.asarray(values[a:a + step])
            yield v[(v >= lo) & (v <= hi)]

    lo, hi, below = float(values.min()), float(values.max()), 0   # below: values < lo
    while lo != hi:
        if sum(len(v) for v in inside(lo, hi)) <= 1 << 16:   # few left: exact at once
            return float(np.partition(np.concatenate(list(inside(lo, hi))), k - below)[k - below])
        counts = sum(np.histogram(v, bins=bins, range=(lo, hi))[0] for v in inside(lo, hi))
        cum = np.cumsum(counts)
        b = int(np.searchsorted(cum, k - below, side="right"))
        below += int(cum[b - 1]) if b > 0 else 0
        edges = np.linspace(lo, hi, bins + 1)
        top = edges[b + 1] if b == bins - 1 else np.nextafter(edges[b + 1], -np.inf)
        chosen = [v for v in inside(edges[b], top) if len(v)]   # tighten to the bin's values
        lo = float(min(v.min() for v in chosen))
        hi = float(max(v.max() for v in chosen))
    return lo


class ScratchArray:
    """Rows of ``width`` float64 appended as a run goes: in memory, or in a scratch file
    (``path``) so memory does not grow with run length; ``rows()`` reads them back."""

    def __init__(self, path: Path | None, width: int):
        self.path, self.width, self.n = path, width, 0
        self._mem: list[np.ndarray] = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("wb")

    def append(self, block) -> None:
        block = np.asarray(block, dtype="<f8").reshape(-1, self.width)
        self.n += len(block)
        if self.path is None:
            self._mem.append(block)
        elif len(block):
            self._file.write(block.tobytes())

    def rows(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows [start, stop) as an (m, width) array; a scratch file is read, not mapped,
        so only these rows are ever in memory."""
        stop = self.n if stop is None else min(stop, self.n)
        if stop <= start:
            return np.empty((0, self.width))
        if self.path is None:
            return np.concatenate(self._mem)[start:stop]
        self._file.flush()
        with self.path.open("rb") as f:
            f.seek(start * self.width * 8)
            return np.fromfile(f, dtype="<f8", count=(stop - start) * self.width).reshape(-1, self.width)

    def column(self) -> "ScratchColumn":
        """Column 0 as a sliceable sequence (``order_statistic`` reads it in slices)."""
        return ScratchColumn(self)

    def close(self) -> None:
        if self.path is not None:
            self._file.close()
            self.path.unlink(missing_ok=True)


class ScratchColumn:
    """Column 0 of a ScratchArray: ``len``, slices, ``min`` and ``max``, read in blocks."""

    BLOCK = 1 << 20

    def __init__(self, array: ScratchArray):
        self.array = array

    def __len__(self) -> int:
        return self.array.n

    def __getitem__(self, s: slice) -> np.ndarray:
        start, stop, _ = s.indices(self.array.n)
        return self.array.rows(start, stop)[:, 0]

    def _blocks(self):
        for a in range(0, len(self), self.BLOCK):
            yield self[a:a + self.BLOCK]

    def min(self) -> float:
        return min(float(b.min()) for b in self._blocks())

    def max(self) -> float:
        return max(float(b.max()) for b in self._blocks())


class DesyncStats:
    """``estimator_desync`` over estimate rows fed tick chunk by chunk (``desync_values``
    of each chunk; a chunk holds whole ticks, so both ends of a link are in it)."""

    def __init__(self, scratch: Path | None = None):
        self.values = ScratchArray(None if scratch is None else scratch / "desync.f64", 1)

    def add(self, estimate_rows) -> None:
        self.values.append(desync_values(estimate_rows))

    def result(self) -> dict:
        n = self.values.n
        if n == 0:
            return {"estimator_desync_max": 0.0, "estimator_desync_p99": 0.0}
        arr = self.values.column()
        return {"estimator_desync_max": float(arr.max()),
                "estimator_desync_p99": order_statistic(arr, min(n - 1, int(0.99 * n)))}

    def close(self) -> None:
        self.values.close()


def desync_values(estimates) -> list[float]:
    """Largest |difference| between the two ends' estimates of the same gamma, over
    links and ticks (both ends start equal from the known gamma_i(0)).

    ``estimates``: rows (t, i, j, gamma_hat_i in i's block of link ij,
    gamma_hat_j in that block), as ``Recorder.estimates``.
    """
    table = {(t, i, j): (own, other) for t, i, j, own, other in estimates}
    out = []
    for (t, i, j), (own_i, est_j) in table.items():
        mirror = table.get((t, j, i))
        if mirror is not None and i < j:
            own_j, est_i = mirror
            out.append(max(abs(own_i - est_i), abs(est_j - own_j)))
    return out

"""The per-tick time series of a run: one row per vehicle per control tick.

Columns (SI, NED): time, vehicle id, true state (position, heading, surge, sway,
yaw rate, all relative to the water), then the autopilot's telemetry
(``autopilot.node.Telemetry.FIELDS``). The CSV is written with shortest
round-trip float formatting, so equal runs give byte-identical files.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from autopilot.node import Telemetry

TRUTH = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_rps")
COLUMNS = ("t_s", "vehicle") + TRUTH + Telemetry.FIELDS


ESTIMATE_COLUMNS = ("t_s", "vehicle", "neighbour", "gamma_hat_own", "gamma_hat_neighbour")


class Recorder:
    def __init__(self):
        self.rows: list[tuple] = []
        self.estimates: list[tuple] = []   # each link block's two estimates, per tick

    def add(self, t_s: float, vehicle: int, truth, telemetry) -> None:
        self.rows.append((t_s, vehicle, *truth, *telemetry))

    def whole_ticks(self, n_vehicles: int) -> int:
        return len(self.rows) // n_vehicles

    def trim_to_whole_ticks(self, n_vehicles: int) -> None:
        """Drop the rows of a tick not every vehicle finished (a run stopped mid-tick)."""
        whole = len(self.rows) - len(self.rows) % n_vehicles
        if whole < len(self.rows):
            last_t = self.rows[whole][0] if whole < len(self.rows) else None
            del self.rows[whole:]
            self.estimates = [e for e in self.estimates if e[0] != last_t]

    def add_estimates(self, t_s: float, vehicle: int, blocks) -> None:
        for nb, own, other in blocks:
            self.estimates.append((t_s, vehicle, nb, own, other))

    def write_estimates_csv(self, path: Path) -> None:
        with Path(path).open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(ESTIMATE_COLUMNS)
            w.writerows(self.estimates)

    def write_csv(self, path: Path) -> None:
        with Path(path).open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(COLUMNS)
            w.writerows(self.rows)

    def columns(self) -> dict[str, np.ndarray]:
        arr = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return {name: arr[:, k] for k, name in enumerate(COLUMNS)}

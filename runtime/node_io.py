"""Files a node process leaves in the run directory for the harness to merge.

``raw/<name>.f64`` holds its per-tick rows (float64, exact), appended ``RowLog.BLOCK``
rows at a time, or every ``RowLog.FLUSH_S`` of wall time (a slow real-time node), as the
run goes, so memory does not grow with run length and a node that dies even by SIGKILL
leaves the rows it had up to its last block, at most a few seconds old; ``raw/<name>.json`` holds the
row width, counters and loop statistics, written when the node ends (also on SIGTERM).
"""
from __future__ import annotations

import json
import resource
import time
from pathlib import Path

import numpy as np


class RowLog:
    """A node's per-tick rows (tuples of numbers, the same width), streamed to disk."""

    BLOCK = 1024
    FLUSH_S = 2.0   # wall time: rows older than this go to disk with the next row

    def __init__(self, run_dir: Path, name: str):
        raw = Path(run_dir) / "raw"
        raw.mkdir(parents=True, exist_ok=True)
        self.path, self.json = raw / f"{name}.f64", raw / f"{name}.json"
        self._file = self.path.open("wb")
        self._rows: list[tuple] = []
        self.width, self.count = 0, 0
        self._due = time.monotonic() + self.FLUSH_S

    def append(self, row: tuple) -> None:
        self._rows.append(row)
        if len(self._rows) >= self.BLOCK or time.monotonic() >= self._due:
            self._flush()

    def extend(self, rows) -> None:
        for row in rows:
            self.append(row)

    def _flush(self) -> None:
        if self._rows:
            block = np.asarray(self._rows, dtype="<f8")
            self.width = block.shape[1]
            self._file.write(block.tobytes())
            self._file.flush()
            self.count += len(self._rows)
            self._rows = []
        self._due = time.monotonic() + self.FLUSH_S

    def close(self, stats: dict) -> None:
        """Write what is left and the statistics (``stats``, CPU times, row width)."""
        self._flush()
        self._file.close()
        stats = dict(stats, cpu=cpu_times(), rows={"width": self.width, "count": self.count})
        self.json.write_text(json.dumps(stats, indent=1, sort_keys=True, default=str))


def cpu_times() -> dict:
    """CPU seconds this process used so far (all its threads)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"user_s": ru.ru_utime, "sys_s": ru.ru_stime}


def read_rows(run_dir: Path, name: str) -> tuple[np.ndarray, dict]:
    """(rows as a disk-backed (n, width) array, stats) of a node's ``RowLog``."""
    raw = Path(run_dir) / "raw"
    stats = json.loads((raw / f"{name}.json").read_text())
    width, count = stats["rows"]["width"], stats["rows"]["count"]
    if count == 0:
        return np.empty((0, width)), stats
    return np.memmap(raw / f"{name}.f64", dtype="<f8", mode="r", shape=(count, width)), stats


class Stalled(RuntimeError):
    """A lockstep peer stopped answering for longer than the stall limit."""

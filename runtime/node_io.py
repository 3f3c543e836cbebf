"""Files a node process leaves in the run directory for the harness (or ``cpf collect``)
to merge.

``raw/<name>.f64`` holds its per-tick rows (float64, exact; the tick in column 0),
appended ``RowLog.BLOCK`` rows at a time, or every ``RowLog.FLUSH_S`` of wall time (a
slow real-time node), as the run goes, so memory does not grow with run length and a
node that dies even by SIGKILL leaves the rows it had up to its last block, at most a
few seconds old. ``raw/<name>.json`` says how to read them: written at the first flush
(the row width, ``ended: "running"``, no count: a reader takes the whole rows the file
holds, a torn last row ignored and counted), then again when the node ends (also on
SIGTERM) with the count, counters and loop statistics. Both writes replace the file
whole (a temporary file renamed), so the json is never half written.

**A restart appends.** A ``RowLog`` opened where ``raw/<name>.f64`` exists (an earlier
instance of the same node in the same run directory) appends to it, after cutting a
torn last row of the earlier instance (SIGKILL in a write); the json's ``instances``
lists every instance (``started_wall``, ``ended``, ``first_row``, ``rows``, the
earlier ones' statistics under ``stats``), the top level being the newest's. Ticks
then leave a gap, never go back; if they do (a node whose clock restarted), the
reader keeps the newest instance's rows from its first tick on and counts the earlier
rows it drops (``read.overlap_rows``). All of this happens at the first flush and at
the close: ``append`` does no more per row than before.
"""
from __future__ import annotations

import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

KILLED = "killed: no report (its rows read up to the last whole one)"


class RowLog:
    """A node's per-tick rows (tuples of numbers, the same width), streamed to disk."""

    BLOCK = 1024
    FLUSH_S = 2.0   # wall time: rows older than this go to disk with the next row

    def __init__(self, run_dir: Path, name: str):
        raw = Path(run_dir) / "raw"
        raw.mkdir(parents=True, exist_ok=True)
        self.path, self.json = raw / f"{name}.f64", raw / f"{name}.json"
        self.started_wall = time.time()
        self._earlier = _earlier_instance(self.path, self.json)   # None: no restart
        if self._earlier is not None:
            print(f"{name}: {self.path} exists: appending to it (a restart of this node; "
                  "a new run wants a new --run-dir)", file=sys.stderr, flush=True)
        self._file = self.path.open("ab" if self._earlier is not None else "wb")
        self._rows: list[tuple] = []
        self.width, self.count = 0, 0       # this instance's rows
        self._before = 0                    # the earlier instances' rows in the file
        self._torn = 0                      # bytes of a torn row they left, cut
        self._instances: list[dict] | None = None   # set at the first flush (``_begin``)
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
            if self._instances is None:
                self._begin()
            self._file.write(block.tobytes())
            self._file.flush()
            self.count += len(self._rows)
            self._rows = []
        self._due = time.monotonic() + self.FLUSH_S

    def _begin(self) -> None:
        """Once per instance, the width known (or at the close of one that wrote none):
        the earlier instances' rows counted (a torn last row cut), the json written."""
        earlier = self._earlier
        if earlier is not None:
            stats, size = earlier
            width = self.width or _width(stats)
            if width and _width(stats) not in (0, width) and size:
                self._set_aside(stats)          # rows of another width: kept apart
                earlier = None
            elif width:
                self._torn = size % (8 * width)
                if self._torn:
                    os.ftruncate(self._file.fileno(), size - self._torn)
                self._before = size // (8 * width)
                self.width = width
            elif size:
                self._before = None   # rows of an unknown width: the reader counts them
        self._instances = _instances(earlier, self._before or 0, self._torn) + [
            {"started_wall": self.started_wall, "ended": "running", "first_row": self._before or 0}]
        self._write_json({"ended": "running", "started_wall": self.started_wall,
                          "rows": {"width": self.width, "count": None},
                          "instances": self._instances})

    def _set_aside(self, stats: dict) -> None:
        """An earlier file of rows of another width (another version of the node): kept
        as ``<name>.earlier-<time>.f64/.json``, this instance starts a new file."""
        self._file.close()
        tag = f"earlier-{int(self.started_wall)}"
        self.path.rename(self.path.with_suffix(f".{tag}.f64"))
        if self.json.exists():
            self.json.rename(self.json.with_suffix(f".{tag}.json"))
        self._file = self.path.open("wb")

    def close(self, stats: dict) -> None:
        """Write what is left and the statistics (``stats``, CPU times, row width, every
        instance of this node in the file)."""
        self._flush()
        if self._instances is None:
            self._begin()
        self._file.close()
        self._instances[-1].update(ended=stats.get("ended", "closed"), rows=self.count)
        count = None if self._before is None else self._before + self.count
        self._write_json(dict(stats, cpu=cpu_times(), started_wall=self.started_wall,
                              rows={"width": self.width, "count": count},
                              instances=self._instances))

    def _write_json(self, stats: dict) -> None:
        tmp = self.json.with_name(self.json.name + ".tmp")
        tmp.write_text(json.dumps(stats, indent=1, sort_keys=True, default=str))
        os.replace(tmp, self.json)


def _earlier_instance(path: Path, json_path: Path) -> tuple[dict, int] | None:
    """(stats of the earlier instance, or {}; the file's size) if ``path`` exists."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None
    try:
        stats = json.loads(json_path.read_text())
    except (OSError, ValueError):   # none (killed before its first flush), or unreadable
        stats = {}
    return (stats if isinstance(stats, dict) else {}), size


def _width(stats: dict) -> int:
    rows = stats.get("rows")
    width = rows.get("width") if isinstance(rows, dict) else None
    return width if isinstance(width, int) and width > 0 else 0


def _instances(earlier: tuple[dict, int] | None, before: int, torn: int) -> list[dict]:
    """The earlier instances' records, the last one's rows, ending and statistics
    filled in from what it left (its final json, or its first-flush one if killed)."""
    if earlier is None:
        return []
    stats, _ = earlier
    listed = stats.get("instances")
    records = [dict(r) for r in (listed if isinstance(listed, list) else []) if isinstance(r, dict)]
    if not records:   # a file of before restarts were recorded, or without any json
        records = [{"started_wall": stats.get("started_wall"), "first_row": 0}]
    last = records[-1]
    first = last.get("first_row") if isinstance(last.get("first_row"), int) else 0
    last["rows"] = max(0, before - first)
    if torn:
        last["torn_bytes"] = torn
    rows = stats.get("rows")
    if not (isinstance(rows, dict) and rows.get("count") is not None):   # never closed
        last["ended"] = KILLED
    else:
        last["ended"] = stats.get("ended", "closed")
        last["stats"] = {k: v for k, v in stats.items() if k not in ("instances", "rows")}
    return records


def cpu_times() -> dict:
    """CPU seconds this process used so far (all its threads)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"user_s": ru.ru_utime, "sys_s": ru.ru_stime}


def read_rows(run_dir: Path, name: str) -> tuple[np.ndarray, dict]:
    """(rows as a disk-backed (n, width) array, stats) of a node's ``RowLog``; what the
    reading found is in ``stats["read"]`` (``row_file``)."""
    raw = Path(run_dir) / "raw"
    stats = json.loads((raw / f"{name}.json").read_text())
    rows, stats["read"] = row_file(raw / f"{name}.f64", stats)
    return rows, stats


def row_file(path: Path, stats: dict, width: int | None = None) -> tuple[np.ndarray, dict]:
    """The rows of ``path`` as its json ``stats`` say (``width`` if it has none), and
    what the reading found: ``rows``, ``torn_bytes`` (a last row cut short, ignored),
    ``missing_rows`` (the json counts more rows than the file holds: a cut copy),
    ``overlap_rows`` (earlier instances' rows the newest's ticks went back over,
    dropped) and ``instances``. ValueError on stats that do not say how to read it."""
    rows_stats = stats.get("rows", {}) if isinstance(stats, dict) else None
    if not isinstance(rows_stats, dict):
        raise ValueError("its 'rows' is not a table")
    said, count = rows_stats.get("width"), rows_stats.get("count")
    width = said if isinstance(said, int) and said > 0 else (width or said or 0)
    if not isinstance(width, int) or width < 0 or (count is not None and (
            not isinstance(count, int) or count < 0)):
        raise ValueError(f"rows width {width!r}, count {count!r}: not counts of rows")
    size = path.stat().st_size if path.exists() else 0
    info = {"rows": 0, "torn_bytes": 0, "missing_rows": 0, "overlap_rows": 0, "instances": 1}
    if width == 0:
        if size:
            raise ValueError(f"{size} bytes of rows, but no row width")
        return np.empty((0, 0)), info
    whole, info["torn_bytes"] = divmod(size, 8 * width)
    if count is not None and stats.get("ended") != "running":
        info["missing_rows"] = max(0, count - whole)
        whole = min(whole, count)
    info["rows"] = whole
    if whole == 0:
        return np.empty((0, width)), info
    rows = np.memmap(path, dtype="<f8", mode="r", shape=(whole, width))
    instances = stats.get("instances")
    starts = sorted({r["first_row"] for r in (instances if isinstance(instances, list) else [])
                     if isinstance(r, dict) and isinstance(r.get("first_row"), int)
                     and 0 < r["first_row"] < whole})
    info["instances"] = 1 + len(starts)
    return _newest_wins(rows, starts, info)


def _newest_wins(rows: np.ndarray, starts: list[int], info: dict):
    """Rows whose ticks a later instance went back over are dropped (counted): the kept
    rows' ticks increase across instances as they do within one."""
    bounds = [0, *starts, len(rows)]
    keep, limit = [], np.inf
    for a, b in reversed(list(zip(bounds, bounds[1:]))):
        n = int(np.searchsorted(np.asarray(rows[a:b, 0]), limit)) if limit < np.inf else b - a
        keep.append((a, a + n))
        if b > a:
            limit = min(limit, float(rows[a, 0]))
    dropped = len(rows) - sum(b - a for a, b in keep)
    if not dropped:
        return rows, info
    info["overlap_rows"], info["rows"] = dropped, len(rows) - dropped
    return np.concatenate([np.asarray(rows[a:b]) for a, b in reversed(keep)]), info


class Stalled(RuntimeError):
    """A lockstep peer stopped answering for longer than the stall limit."""

"""What the nodes of a field run left, found in the directories ``cpf collect`` is given
and read without trusting any of it (docs/deployment.md, "Collecting a field run").

A node directory is what ``cpf router | plant | autopilot --run-dir D`` writes: ``raw/``
(``plant-<i>``, ``autopilot-<i>``, ``estimates-<i>``: ``.f64`` rows and ``.json``
statistics; ``router.json``), ``router.jsonl``, ``mavlink/fc-<i>.tlog`` (the plant's),
``mavlink/vehicle-<i>.tlog`` (the autopilot's) and ``scenario.resolved.toml``. A PATH is
one, or a directory holding some (one level down). Every file is checked before it is
read (runtime/files.py): a regular file, a json of at most ``JSON_MAX_BYTES``, rows of
the width their kind has; anything else is one ConfigError naming the file.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.node import Telemetry
from runtime.errors import ConfigError
from runtime.files import check_directory, check_file, read_file, resolved
from runtime.node_io import row_file
from sil.results.record import TRUTH

JSON_MAX_BYTES = 64 * 2**20        # a node's statistics (events, parameter changes, ...)
ROWS_MAX_BYTES = 2**44             # a row file: disk-backed, never read whole
MAX_ENTRIES = 10_000               # a PATH's directories looked at
WIDTHS = {"plant": 1 + len(TRUTH), "autopilot": 1 + len(Telemetry.FIELDS), "estimates": 4}
RAW_FILE = re.compile(r"(plant|autopilot|estimates)-([0-9]{1,3})\.(f64|json)")
TLOG_FILE = re.compile(r"(fc|vehicle)-([0-9]{1,3})\.tlog")
OWNER = {"plant": "plant", "autopilot": "autopilot", "estimates": "autopilot",
         "fc": "plant", "vehicle": "autopilot"}


@dataclass
class Found:
    """Every node directory (resolved) and what it holds, by node ("router", "plant-2",
    "autopilot-2"); ``scenarios``: the scenario.resolved.toml files."""
    homes: dict[Path, list[str]] = field(default_factory=dict)
    home_of: dict[str, Path] = field(default_factory=dict)
    scenarios: list[Path] = field(default_factory=list)
    duplicates: list[tuple[str, Path, Path]] = field(default_factory=list)

    def check_unique(self) -> None:
        """ConfigError for a node found in two directories, naming both."""
        for name, one, other in self.duplicates[:1]:
            raise ConfigError(f"collect: {name} found in both {one} and {other}: one run's "
                              "node has one directory (two runs mixed up, or a copy given "
                              "twice?)")

    def file(self, node: str, *parts: str) -> Path | None:
        home = self.home_of.get(node)
        return None if home is None else home.joinpath(*parts)


def node_dir_names(d: Path) -> list[str]:
    """The nodes whose files directory ``d`` holds (a sorted list; empty: none)."""
    names = set()
    for sub, pattern in (("raw", RAW_FILE), ("mavlink", TLOG_FILE)):
        folder = d / sub
        if folder.is_dir():
            for entry in _entries(folder):
                m = pattern.fullmatch(entry.name)
                if m:
                    names.add(f"{OWNER[m.group(1)]}-{int(m.group(2))}")
    if (d / "router.jsonl").is_file() or (d / "raw" / "router.json").is_file():
        names.add("router")
    return sorted(names, key=_node_order)


def _node_order(name: str):
    role, _, i = name.partition("-")
    return (int(i) if i else 0, ("router", "plant", "autopilot").index(role))


def _entries(d: Path) -> list[Path]:
    out = []
    with os.scandir(d) as it:
        for n, entry in enumerate(it):
            if n >= MAX_ENTRIES:
                raise ConfigError(f"{d}: more than {MAX_ENTRIES} entries: not a node directory")
            out.append(Path(entry.path))
    return sorted(out)


def discover(paths: list[Path]) -> Found:
    """The node directories of ``paths`` (each one, and those one level down);
    ConfigError for a PATH that does not exist, is not a directory or holds no node
    files; a node found in two directories is noted (``Found.check_unique``)."""
    found = Found()
    for path in paths:
        check_directory(path, "collect: PATH")
        homes = [path] + [c for c in _entries(path) if c.is_dir() and not _collected(c)]
        got = False
        for home in homes:
            names = node_dir_names(home)
            if not names:
                continue
            got = True
            key = resolved(home)
            if key in found.homes:
                continue   # given twice (a PATH and its parent)
            found.homes[key] = names
            if (key / "scenario.resolved.toml").is_file():
                found.scenarios.append(key / "scenario.resolved.toml")
        if not got:
            raise ConfigError(f"collect: {path} holds no node files (raw/plant-<i>.*, "
                              "raw/autopilot-<i>.*, raw/router.json, router.jsonl or "
                              "mavlink/*.tlog), in it or in a directory of it")
    for home, names in found.homes.items():
        for name in names:
            other = found.home_of.setdefault(name, home)
            if other != home:
                found.duplicates.append((name, other, home))
    return found


def _collected(d: Path) -> bool:
    """A run directory an earlier ``cpf collect`` made (its tlogs are copies)."""
    try:
        with (d / ".cpf-run").open("rb") as f:
            return f.read(64).startswith(b"made by cpf collect")
    except OSError:
        return False


def read_json(path: Path, what: str = "node statistics file") -> dict:
    """A json table of at most JSON_MAX_BYTES; ConfigError naming the file otherwise."""
    data = read_file(path, what, JSON_MAX_BYTES)
    try:
        value = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"{what} {path}: is not valid JSON ({str(exc)[:80]}); remove it to "
                          "read the rows without their statistics") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{what} {path}: is not a JSON table")
    return value


@dataclass
class NodeRows:
    """One row file as read: ``rows`` (n, width), ``stats`` (its json, or what stands for
    it), ``read`` (node_io.row_file's findings), ``json`` False if it had none."""
    name: str
    path: Path
    rows: np.ndarray
    stats: dict
    read: dict
    json: bool


def read_node_rows(found: Found, name: str) -> NodeRows | None:
    """``raw/<name>.f64`` and its json from the directory of its node (None: neither
    there); rows of another width than its kind's, or a json that does not say how to
    read them: ConfigError naming the file."""
    kind, _, vid = name.partition("-")
    home = found.home_of.get(f"{OWNER[kind]}-{vid}")
    if home is None:
        return None
    f64, js = home / "raw" / f"{name}.f64", home / "raw" / f"{name}.json"
    has_f64, has_json = os.path.lexists(f64), os.path.lexists(js)
    if not has_f64 and not has_json:
        return None
    if has_f64:
        check_file(f64, "row file", ROWS_MAX_BYTES)
    width = WIDTHS[kind]
    if has_json:
        stats = read_json(js)
    else:   # killed before its first flush (or the json was lost): the kind's width
        stats = {"ended": "running", "rows": {"width": width, "count": None}}
    said = stats.get("rows", {}).get("width") if isinstance(stats.get("rows"), dict) else None
    if said not in (None, 0, width):
        raise ConfigError(f"{js}: says rows of {said!r} columns; a {kind} row has {width} "
                          f"(tick + {width - 1}): not this project's {name}")
    try:
        rows, read = row_file(f64, stats, width)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"{f64 if has_f64 else js}: cannot be read as rows ({exc})") from None
    if rows.size and rows.shape[1] != width:
        raise ConfigError(f"{f64}: rows of {rows.shape[1]} columns; a {kind} row has {width}")
    if not has_json:
        read["no_json"] = True
    return NodeRows(name, f64, rows if rows.size else np.empty((0, width)), stats, read, has_json)


class TickRows:
    """A node's rows window by window (tick in column 0), each block checked as it is
    first read: whole, finite, increasing ticks in [0, ``max_tick``] (``per_tick``: several
    rows a tick, as the estimates have, one per neighbour); the ticks it skips are noted
    in ``gaps`` ((first missing, last missing), the first 100)."""

    BLOCK = 4096

    def __init__(self, label: str, rows: np.ndarray, max_tick: int, per_tick: bool = False):
        self.label, self.rows, self.max_tick, self.per_tick = label, rows, max_tick, per_tick
        self.pos, self.last, self.first = 0, -1, None
        self.gaps: list[tuple[int, int]] = []
        self.gap_count = 0
        self._block_at, self._block = -1, None

    def _read(self) -> np.ndarray:
        if self._block_at != self.pos:
            block = np.asarray(self.rows[self.pos:self.pos + self.BLOCK], dtype=float)
            t = block[:, 0]
            prev = np.concatenate([[self.last], t[:-1]])
            bad = ~(np.isfinite(t) & (t == np.floor(t)) & (t >= 0) & (t <= self.max_tick)
                    & ((t >= prev) if self.per_tick else (t > prev)))
            if bad.any():
                j = int(np.argmax(bad))
                after = f" after tick {prev[j]:.0f}" if self.pos + j else ""
                raise ConfigError(
                    f"{self.label}: row {self.pos + j} has tick {float(t[j]):g}{after}: not "
                    f"increasing whole ticks within the run's {self.max_tick} (a file damaged, "
                    "or rows of another width than its json says)")
            self._block_at, self._block = self.pos, block
        return self._block

    def next_tick(self) -> int | None:
        if self.pos >= len(self.rows):
            return None
        return int(self._read()[0, 0])

    def before(self, end_tick: int) -> np.ndarray:
        """The next rows whose tick is < ``end_tick``."""
        out = []
        while self.pos < len(self.rows):
            block = self._read()
            n = int(np.searchsorted(block[:, 0], end_tick))
            out.append(block[:n])
            self._note(block[:n, 0])
            self.pos += n
            if n < len(block):
                break
        return np.concatenate(out) if out else np.empty((0, self.rows.shape[1]))

    def _note(self, ticks: np.ndarray) -> None:
        if not len(ticks):
            return
        if self.first is None:
            self.first = int(ticks[0])
        steps = np.diff(np.concatenate([[self.last], ticks]))
        for j in np.flatnonzero(steps > 1):
            self.gap_count += 1
            if len(self.gaps) < 100:
                self.gaps.append((int(ticks[j] - steps[j] + 1), int(ticks[j] - 1)))
        self.last = int(ticks[-1])


def states_array(states: dict) -> np.ndarray:
    """{tick: 6 numbers} (comms/tlog_reader.py) as rows (tick, *state), ticks increasing."""
    if not states:
        return np.empty((0, WIDTHS["plant"]))
    return np.array([(k, *states[k]) for k in sorted(states)], dtype=float)


def copy_ledger(src: Path, dst: Path, max_line: int = 2**20) -> dict:
    """router.jsonl's whole, readable lines to ``dst``; the last line cut short (a router
    killed in a write), a line that is not a JSON record or longer than ``max_line``:
    skipped and counted. Returns the counts and the message fates of the records kept."""
    check_file(src, "ledger", ROWS_MAX_BYTES)
    counts = {"records": 0, "partial_last_line": 0, "unreadable_lines": 0, "last_t_send": None}
    fates = {"delivered": 0, "dropped": 0, "in_flight": 0}
    with src.open("rb") as f, dst.open("wb") as out:
        while line := f.readline(max_line + 1):
            if not line.endswith(b"\n"):
                if len(line) > max_line:   # an overlong line: skipped to its end
                    while (rest := f.readline(max_line + 1)) and not rest.endswith(b"\n"):
                        pass
                    counts["unreadable_lines"] += 1
                    continue
                counts["partial_last_line"] += 1
                break
            try:
                rec = json.loads(line)
                fate, t_send = rec["fate"], float(rec["t_send"])
            except (ValueError, KeyError, TypeError):
                counts["unreadable_lines"] += 1
                continue
            out.write(line)
            counts["records"] += 1
            counts["last_t_send"] = t_send
            key = "delivered" if fate == "delivered" else \
                "dropped" if str(fate).startswith("dropped") else "in_flight"
            fates[key] += 1
    counts["messages"] = {"messages_submitted": counts["records"],
                          "messages_delivered": fates["delivered"],
                          "messages_dropped": fates["dropped"],
                          "messages_in_flight": fates["in_flight"]}
    return counts

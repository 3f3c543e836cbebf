"""A sweep's plan (``cpf sweep``): settings (a grid and/or a list of ``--set`` override
sets) times seeds, one run each with a stable id; validation before anything runs; the
resume rule.

A run is exactly ``cpf run SCENARIO --mode M --seed S [--duration D] --set ...`` in a
subprocess (sil/sweeps/local_pool.py, sil/sweeps/dask_pool.py), so its numbers are those of
``cpf run`` with the same seed. Its id depends only on its own overrides and seed
(``coordination.epsilon2_m=0.5-seed7``; ``base-seed7`` without overrides), so a grown
or reordered plan still finds the runs it has already made.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from runtime.errors import ConfigError
from runtime.files import name_problem, resolved, shown

MAX_RUNS = 10_000          # a typo such as --seeds 1-100000000 is refused, not started
MAX_SEED = 2**63 - 1       # run.seed's range (runtime/config_run.py)
RUN_FILE = "run.json"      # the spec a run was made with, beside its metrics.json
MODES = ("inprocess", "lockstep")
_SAFE = re.compile(r"^[A-Za-z0-9._-]+$")
RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=+~-]*")   # a slug (point_slug) and -seed<N>
RUN_ID_MAX = 128

Override = tuple[str, str]  # (dotted key, value as TOML text, read by runtime/overrides.py)


def parse_seeds(text: str) -> list[int]:
    """``"1-100"``, ``"1,2,5"``, ``"1-10,20-30"`` -> sorted distinct seeds (ConfigError)."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise ConfigError(f"--seeds {text!r}: '{part}' is not a seed (a whole number >= 0) "
                              "or a range A-B; e.g. --seeds 1-100 or --seeds 1,2,5")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise ConfigError(f"--seeds {text!r}: range {part} goes down (write {hi}-{lo})")
        if hi > MAX_SEED:
            raise ConfigError(f"--seeds {text!r}: {hi} is above run.seed's maximum 2**63-1")
        if hi - lo + 1 + len(seeds) > MAX_RUNS:
            raise ConfigError(f"--seeds {text!r}: more than {MAX_RUNS} seeds")
        seeds.update(range(lo, hi + 1))
    return sorted(seeds)


def split_values(text: str) -> list[str]:
    """``0.1,0.5,[0.2, 0.1]`` -> items, splitting on commas outside brackets and quotes."""
    items, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    items.append("".join(cur).strip())
    return items


def parse_grid(item: str) -> tuple[str, list[str]]:
    """``--grid KEY=V1,V2,...`` -> (key, [value texts])."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"--grid {item!r}: expected KEY=V1,V2,..., e.g. "
                          "--grid coordination.epsilon2_m=0.1,0.5,1")
    values = split_values(raw) if raw.strip() else []
    if not values or any(not v for v in values):
        raise ConfigError(f"--grid {item!r}: an empty value list or an empty item; "
                          "give at least one value, e.g. --grid coordination.epsilon2_m=0.5")
    if len(set(values)) != len(values):
        raise ConfigError(f"--grid {item!r}: a value is listed twice")
    return key, values


def parse_set(item: str) -> Override:
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. "
                          "--set coordination.epsilon2_m=0.5")
    return key, raw.strip()


def point_slug(point: tuple[Override, ...]) -> str:
    """The readable, stable part of a run id; a hash is appended when the text would not
    be a faithful (unambiguous, file-name safe, short) rendering of the overrides."""
    if not point:
        return "base"
    words = [f"{k}={v}" for k, v in point]
    slug = "+".join(words)
    faithful = (all(_SAFE.match(k) and _SAFE.match(v) for k, v in point) and len(slug) <= 80
                and ".." not in slug)
    if faithful:
        return slug
    digest = hashlib.sha1(json.dumps(point).encode()).hexdigest()[:8]
    safe = re.sub(r"\.{2,}", ".", re.sub(r"[^A-Za-z0-9._=+-]", "", slug))[:60]
    return f"{safe}~{digest}"


def check_run_id(run_id: str) -> str:
    """A run id becomes a directory name (OUT/runs/<run-id>): runtime/files.py's rule
    with '=', '+' and '~' allowed, at most RUN_ID_MAX characters; ConfigError else."""
    problem = name_problem(run_id, RUN_ID_MAX, RUN_ID,
                           "letters, digits, '.', '_', '-', '=', '+' and '~'")
    if problem:
        raise ConfigError(f"run id {shown(run_id)}: {problem}")
    return run_id


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: what ``cpf run`` is given (``point`` = the setting's overrides)."""

    run_id: str
    scenario: str                      # absolute path
    mode: str
    seed: int
    duration_s: float | None
    fixed: tuple[Override, ...]        # --set for every run
    point: tuple[Override, ...]        # this setting's grid/list overrides

    @property
    def overrides(self) -> list[str]:
        return [f"{k}={v}" for k, v in self.fixed + self.point]

    def scenario_overrides(self) -> list[str]:
        """As ``cpf run`` builds them (runtime/run_command.scenario_overrides)."""
        extra = self.overrides + [f"run.seed={self.seed}"]
        if self.duration_s is not None:
            extra.append(f"run.duration_s={float(self.duration_s)!r}")
        return extra

    def run_args(self, out: Path, plots: bool) -> list[str]:
        """The arguments after ``cpf``: one ``cpf run`` writing ``out``."""
        args = ["run", self.scenario, "--mode", self.mode, "--seed", str(self.seed),
                "--out", str(out), "--quiet"]
        if self.duration_s is not None:
            args += ["--duration", repr(float(self.duration_s))]
        for o in self.overrides:
            args += ["--set", o]
        if self.mode != "inprocess":
            args += ["--port-base", "auto"]    # parallel runs never share ports
        if not plots:
            args.append("--no-plots")
        return args

    def spec(self) -> dict:
        """What makes two runs the same run (stored in run.json, compared on resume)."""
        return {"scenario": self.scenario, "overrides": self.overrides, "seed": self.seed,
                "mode": self.mode, "duration_s": self.duration_s}


@dataclass
class Plan:
    scenario: Path
    mode: str
    seeds: list[int]
    points: list[tuple[Override, ...]]
    fixed: tuple[Override, ...] = ()
    duration_s: float | None = None
    runs: list[RunSpec] = field(default_factory=list)

    @property
    def point_keys(self) -> list[str]:
        """Every key a setting overrides, in first-seen order (the summary's columns)."""
        return list(dict.fromkeys(k for p in self.points for k, _ in p))


def make_plan(scenario: Path, mode: str, seeds: list[int], *, grid=(), sets=(), fixed=(),
              duration_s: float | None = None) -> Plan:
    """Settings = every override set in ``sets`` (default: one empty set) combined with
    every point of ``grid`` ([(key, [values])], cartesian, in the given order); each
    setting runs every seed. Checks the shape only; ``validate`` loads the scenario."""
    if mode not in MODES:
        raise ConfigError(f"--mode {mode!r}: a sweep runs {' or '.join(MODES)}")
    if not seeds:
        raise ConfigError("--seeds: no seed given (e.g. --seeds 1-10)")
    keys = [k for k, _ in grid]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--grid: a key is given twice ({', '.join(keys)})")
    grid_points = [tuple(zip(keys, combo)) for combo in
                   itertools.product(*(values for _, values in grid))]
    points = []
    for s in (list(sets) or [()]):
        clash = {k for k, _ in s} & set(keys)
        if clash:
            raise ConfigError(f"key {sorted(clash)[0]!r} is both in the grid and in an override set")
        points += [tuple(s) + g for g in grid_points]
    if len(set(points)) != len(points):
        raise ConfigError("two settings of the sweep are the same")
    fixed = tuple(fixed)
    fixed_keys = [k for k, _ in fixed]
    for key in fixed_keys + [k for p in points for k, _ in p]:
        if key == "run.seed":
            raise ConfigError("run.seed is set by --seeds, not by --set or --grid")
        if key == "run.duration_s" and duration_s is not None:
            raise ConfigError("run.duration_s is given both by --duration and by an override")
    both = sorted(set(fixed_keys) & {k for p in points for k, _ in p})
    if both:
        raise ConfigError(f"key {both[0]!r} is both a --set (every run) and a setting of the sweep")
    total = len(points) * len(seeds)
    if total > MAX_RUNS:
        raise ConfigError(f"the sweep has {len(points)} settings x {len(seeds)} seeds = {total} "
                          f"runs; at most {MAX_RUNS}")
    plan = Plan(resolved(scenario), mode, list(seeds), points, fixed, duration_s)
    plan.runs = [RunSpec(check_run_id(f"{point_slug(p)}-seed{s}"), str(plan.scenario), mode, s, duration_s,
                         fixed, p) for p in points for s in seeds]
    ids = [r.run_id for r in plan.runs]
    if len(set(ids)) != len(ids):        # only if two settings differ in unsafe characters
        raise ConfigError("two settings give the same run id; write their values alike")
    return plan


def validate(plan: Plan) -> None:
    """Load the scenario with every setting's overrides (at the lowest and highest seed)
    and check it can run in the plan's mode: ConfigError naming the setting, else None."""
    from runtime.config import load_scenario
    from runtime.run_end import check_runnable

    for point in plan.points:
        for seed in sorted({plan.seeds[0], plan.seeds[-1]}):
            spec = RunSpec("check", str(plan.scenario), plan.mode, seed, plan.duration_s,
                           plan.fixed, point)
            try:
                check_runnable(load_scenario(plan.scenario, spec.scenario_overrides()).scenario,
                               plan.mode)
            except ConfigError as exc:
                where = f"setting {point_slug(point)}: " if point else ""
                raise ConfigError(f"{where}{exc}") from None


def read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_done(run_dir: Path, spec: RunSpec) -> bool:
    """A run is kept (skipped on resume) only if it completed with the same spec."""
    record = read_json(run_dir / RUN_FILE)
    metrics = read_json(run_dir / "metrics.json")
    return (record is not None and record.get("spec") == spec.spec()
            and metrics is not None and metrics.get("status") == "completed")


def write_record(run_dir: Path, spec: RunSpec, exit_code: int | None, where: str) -> None:
    """run.json once a run has ended (a missing one means: not finished, redo it)."""
    if run_dir.is_dir():
        (run_dir / RUN_FILE).write_text(json.dumps(
            {"run_id": spec.run_id, "spec": spec.spec(), "exit_code": exit_code,
             "where": where}, indent=2) + "\n")

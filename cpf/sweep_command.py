"""``cpf sweep``: plan and validate (nothing runs if anything is wrong), skip the runs a
previous invocation completed, run the rest (local pool or Dask), write the summary.

Exit status: 0 every run completed, 1 a run failed (or the scheduler cannot be
reached), 2 bad input (nothing run), 130 or 143 interrupted by SIGINT or SIGTERM (finished runs kept, the summary
written with them).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from runtime.errors import ConfigError
from runtime.files import TOML_MAX_BYTES, check_file, path_inside, resolved

SWEEP_MARKER = ".cpf-sweep"


def plan_from_args(args):
    """The Plan of the command line and/or sweep file (ConfigError on anything wrong)."""
    from sil.sweeps.plan import make_plan, parse_grid, parse_seeds, parse_set

    spec = {"scenario": None, "mode": None, "seeds": None, "duration_s": None,
            "set": [], "grid": [], "points": []}
    if args.file is not None:
        from runtime.sweep_file import load_sweep_file
        if args.scenario is not None:
            raise ConfigError(f"give the scenario either as SCENARIO ({args.scenario}) or in "
                              f"the sweep file ({args.file}), not both")
        spec = load_sweep_file(args.file)
    elif args.scenario is None:
        raise ConfigError("no scenario: cpf sweep SCENARIO --seeds 1-10 ... or cpf sweep --file "
                          "sweep.toml")
    scenario = args.scenario if args.scenario is not None else spec["scenario"]
    check_file(scenario, "scenario file", TOML_MAX_BYTES)   # runtime/files.py
    seeds_text = args.seeds if args.seeds is not None else spec["seeds"]
    if seeds_text is None:
        raise ConfigError("--seeds: which seeds? e.g. --seeds 1-100 or --seeds 1,2,5")
    duration = args.duration if args.duration is not None else spec["duration_s"]
    if duration is not None and not (0 < duration <= 1e6):
        raise ConfigError(f"--duration {duration:g}: expected 0 < S <= 1e6 seconds")
    file_keys = {k for k, _ in spec["grid"]}
    grid = list(spec["grid"])
    for item in args.grid:
        key, values = parse_grid(item)
        if key in file_keys:
            raise ConfigError(f"--grid {key}: the sweep file has a grid of {key} already")
        grid.append((key, values))
    fixed = list(spec["set"]) + [parse_set(item) for item in args.overrides]
    keys = [k for k, _ in fixed]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--set: a key is given twice ({', '.join(keys)})")
    return make_plan(Path(scenario), args.mode or spec["mode"] or "inprocess",
                     parse_seeds(seeds_text), grid=grid, sets=spec["points"], fixed=fixed,
                     duration_s=duration)


def default_out(plan, args) -> Path:
    if args.file is not None:
        name = f"sweep-{Path(args.file).stem}"
    else:
        from runtime.config import load_scenario
        name = f"sweep-{load_scenario(plan.scenario).scenario.run.name}"
    return path_inside(Path("runs"), name, "sweep directory")


def prepare_sweep_dir(out: Path, create: bool = True) -> Path:
    """OUT, made or reused; a non-empty directory a sweep did not make is refused."""
    path = resolved(out)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a directory")
    if path.is_dir() and any(path.iterdir()) and not (path / SWEEP_MARKER).is_file():
        raise ConfigError(f"--out {out}: directory exists, is not empty and was not made by "
                          f"'cpf sweep' (no {SWEEP_MARKER} in it); choose another --out")
    if not create:
        return path
    try:
        (path / "runs").mkdir(parents=True, exist_ok=True)
        (path / SWEEP_MARKER).write_text("made by cpf sweep: runs/<run-id> are cpf run "
                                         "directories, summary.csv and plots/ sum them up\n")
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create it ({exc.strerror})") from None
    return path


def write_plan(out: Path, plan, where: str) -> None:
    (out / "sweep.json").write_text(json.dumps({
        "scenario": str(plan.scenario), "mode": plan.mode, "seeds": plan.seeds,
        "duration_s": plan.duration_s, "set": [f"{k}={v}" for k, v in plan.fixed],
        "settings": [[f"{k}={v}" for k, v in p] for p in plan.points],
        "runs": len(plan.runs), "where": where}, indent=1) + "\n")


def sweep_command(args) -> int:
    from sil.sweeps.plan import is_done, validate

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: expected at least 1")
    for name in ("run_timeout", "connect_timeout"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ConfigError(f"--{name.replace('_', '-')} {value:g}: expected a positive number of seconds")
    plan = plan_from_args(args)
    validate(plan)                      # every setting loads and can run: else exit 2 here
    out = prepare_sweep_dir(args.out if args.out is not None else default_out(plan, args),
                            create=False)
    todo = [r for r in plan.runs if not is_done(out / "runs" / r.run_id, r)]
    skipped = len(plan.runs) - len(todo)
    if args.scheduler:
        from sil.sweeps.dask_pool import DaskPool
        pool = DaskPool(out, args.scheduler, args.run_plots, args.run_timeout,
                        args.connect_timeout or 10.0)
        where = f"dask {args.scheduler}"
    else:
        from sil.sweeps.local_pool import LocalPool
        jobs = args.jobs or os.cpu_count() or 1
        pool = LocalPool(out, jobs, args.run_plots, args.run_timeout)
        where = f"local, {jobs} jobs"
    pool.prepare(todo)                  # Dask: what each task ships (ConfigError: exit 2)
    if todo:
        pool.connect()                  # Dask: RuntimeError (exit 1), nothing written
    try:
        return _sweep(args, plan, prepare_sweep_dir(out), todo, skipped, pool, where)
    finally:
        pool.close()


def _sweep(args, plan, out: Path, todo, skipped: int, pool, where: str) -> int:
    from sil.sweeps.summary import digest, plot_boxes, rows, write_csv

    write_plan(out, plan, where)
    show = not args.quiet and sys.stderr.isatty()
    outcomes, failed = {}, [0]
    from tqdm import tqdm
    bar = tqdm(total=len(plan.runs), initial=skipped, unit="run", desc="sweep",
               disable=not show, dynamic_ncols=True)
    bar.set_postfix_str(f"failed 0, {skipped} done before", refresh=False)

    def on_done(spec, outcome):
        outcomes[spec.run_id] = outcome
        failed[0] += outcome.exit_code != 0
        bar.update(1)
        bar.set_postfix_str(f"failed {failed[0]}, {skipped} done before", refresh=False)

    _STOP["signum"] = signal.SIGINT
    previous = signal.signal(signal.SIGTERM, _interrupt)   # SIGTERM stops it as Ctrl-C does
    start, interrupted = time.monotonic(), False
    try:
        if todo:
            pool.run(todo, on_done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        signal.signal(signal.SIGTERM, previous)
    held = signal.signal(signal.SIGINT, signal.SIG_IGN) if interrupted else None
    try:
        table = rows(out, plan, outcomes)
        write_csv(out / "summary.csv", plan, table)
        plot_boxes(out / "plots", plan, table)
    finally:
        if held is not None:
            signal.signal(signal.SIGINT, held)
    done = sum(r["status"] == "completed" for r in table)
    bad = [r for r in table if r["status"] != "completed"]
    head = (f"{len(plan.runs)} runs ({len(plan.points)} settings x {len(plan.seeds)} seeds), "
            f"{done} completed ({skipped} before this invocation), {len(bad)} not; "
            f"{time.monotonic() - start:.1f} s; summary {out / 'summary.csv'}")
    if interrupted:
        print(f"cpf: sweep interrupted; every run it started has been stopped; {head}",
              file=sys.stderr)
        return 128 + _STOP["signum"]
    if not args.quiet:
        print(f"cpf sweep: {head}")
        print(digest(plan, table))
    for r in bad[:10]:
        print(f"cpf sweep: {r['run_id']}: {r['status']}", file=sys.stderr)
    return 1 if bad else 0


_STOP = {"signum": signal.SIGINT}   # what interrupted the sweep: its exit status is 128 + it


def _interrupt(signum, frame):
    _STOP["signum"] = signum
    raise KeyboardInterrupt

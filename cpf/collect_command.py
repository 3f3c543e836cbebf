"""``cpf collect``, two modes.

``cpf collect RUN_DIR``: finish the run directory of a multi-process run whose
``cpf run`` was killed (SIGKILL, a crash of the machine's session, ...). Such a run's
processes got SIGTERM from the kernel when their parent died (PR_SET_PDEATHSIG) and
wrote their rows (``raw/<process>.f64``, appended as they went) and statistics, but
nobody merged them. This merges them exactly as ``cpf run`` would have
(timeseries.csv, estimates.csv, metrics.json, no figures), with ``status`` =
``failed: cpf run was killed at ...; merged by cpf collect``. It refuses, naming the
reason (exit 2), anything else: a directory not made by ``cpf run``, a run that ended
(its metrics.json says how), one whose ``cpf run`` is still alive, an in-process run
(whose rows are already in timeseries.csv), or one without rows to merge.

``cpf collect PATH [PATH ...] [--scenario S.toml] [--out DIR]``: a field run, whose
nodes were started by hand, each with its own ``--run-dir`` (docs/deployment.md,
"Collecting a field run"): the node directories are found in the PATHs, read without
being changed, and merged into a new run directory (default runs/<name>-collected,
never overwritten). sil/runner/field_collect.py does the merge; here are the run
directory and what is printed. Anything refused (exit 2) leaves nothing written.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

from runtime.errors import ConfigError


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read()
    except OSError:
        return False
    return b"cpf.cli" in cmdline or b"cpf" in cmdline


def collect_command(args) -> int:
    from sil.results.outputs import MARKER
    paths = list(args.paths)
    if len(paths) == 1 and (paths[0] / MARKER).is_file() and args.scenario is None \
            and args.out is None:
        return finish_killed_run(paths[0])
    try:
        return collect_field_command(args)
    except OSError as exc:   # a file that cannot be read (permissions, I/O), or a race
        raise ConfigError(f"collect: {exc.filename or ''}: {exc.strerror or exc}") from None


def finish_killed_run(run_dir: Path) -> int:
    from runtime.config import load_scenario
    from cpf.run_command import summary, write_outputs, writer
    from sil.runner.multiprocess import collect
    from sil.results.outputs import MARKER

    if not (run_dir / MARKER).is_file():
        raise ConfigError(f"{run_dir}: not a run directory (no {MARKER} in it)")
    try:
        status = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{run_dir}/metrics.json: unreadable ({exc})") from None
    if status.get("status") != "running":
        raise ConfigError(f"{run_dir}: the run ended ({status.get('status')!r}); nothing to collect")
    if isinstance(status.get("pid"), int) and _alive(status["pid"]):
        raise ConfigError(f"{run_dir}: its cpf run (pid {status['pid']}) is still running")
    mode = status.get("mode")
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"{run_dir}: mode {mode!r}: only lockstep and real-time runs leave "
                          "rows to merge (an in-process run streams its rows itself)")
    if not (run_dir / "raw").is_dir():
        raise ConfigError(f"{run_dir}: no raw/ rows to merge")
    loaded = load_scenario(run_dir / "scenario.resolved.toml")
    why = f"failed: cpf run was killed (pid {status.get('pid')}); merged by cpf collect"
    try:
        result = collect(loaded, mode, run_dir, why, writer(run_dir, loaded))
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{run_dir}: the processes' rows cannot be merged ({exc})") from None
    metrics = write_outputs(run_dir, loaded, result, SimpleNamespace(mode=mode, no_plots=True))
    if "formation_error_rms_m" in metrics:
        print(summary(run_dir, metrics))
    print(f"cpf: collected {metrics['sim_time_s']:g} s of sim time into {run_dir} "
          f"(status: {metrics['status']})")
    return 0


# ---- a field run -------------------------------------------------------------------------

def _out_dir(out: Path | None, loaded, paths: list[Path], found) -> Path:
    """The new run directory: not an existing one (never overwritten), nor inside what
    is collected; ConfigError (nothing written) otherwise."""
    from runtime.files import path_inside, resolved
    if out is None:
        out = path_inside(Path("runs"), f"{loaded.scenario.run.name}-collected",
                          "run directory", "--out")
    path = resolved(out)
    if os.path.lexists(out):
        if not path.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a directory")
        if any(path.iterdir()):
            raise ConfigError(f"--out {out}: exists and is not empty; cpf collect never "
                              "overwrites a run directory (choose another --out)")
    for given in [resolved(p) for p in paths] + list(found.homes):
        if path == given or given in path.parents:
            raise ConfigError(f"--out {out}: inside {given}, which is collected from; the "
                              "inputs are never written to (choose --out elsewhere)")
    return Path(out)


def _sources(found, scenario: str, notes: list[str], record: dict, ids) -> dict:
    """metrics.json ``sources``: which directories held which nodes, which are missing,
    how each node's rows read (restarts, torn or dropped rows, no report)."""
    nodes = {}
    for name, node in record["nodes"].items():
        if node is None:
            continue
        ended = node.stats.get("ended")
        nodes[name] = {"file": str(node.path), **{k: v for k, v in node.read.items() if v}}
        if ended is not None:
            nodes[name]["ended"] = "no report (killed?)" if ended == "running" else ended
    router = found.file("router", "raw", "router.json")
    if router is not None:
        nodes["router"] = {"file": None, "ended": "no report (killed?)"} if not router.exists() \
            else {"file": str(router), "ended": record["router"].get("ended", "completed")}
    if record["ledger"] is not None:
        nodes["router.jsonl"] = {k: v for k, v in record["ledger"].items() if k != "messages"}
    return {"directories": {str(d): names for d, names in found.homes.items()},
            "scenario": scenario, "missing": missing_nodes(found, ids),
            "nodes": nodes, "notes": notes}


def missing_nodes(found, ids) -> list[str]:
    expected = ["router"] + [f"{r}-{i}" for i in ids for r in ("plant", "autopilot")]
    return [n for n in expected if n not in found.home_of]


def _copy_tlogs(found, ids, out: Path) -> None:
    """The vehicles' tlogs into ``out``/mavlink, as a run directory holds them."""
    from runtime.files import check_file
    from sil.runner.field_sources import ROWS_MAX_BYTES
    for i in ids:
        for node, name in ((f"plant-{i}", f"fc-{i}.tlog"), (f"autopilot-{i}", f"vehicle-{i}.tlog")):
            src = found.file(node, "mavlink", name)
            if src is not None and src.is_file():
                check_file(src, "tlog", ROWS_MAX_BYTES)
                (out / "mavlink").mkdir(exist_ok=True)
                shutil.copyfile(src, out / "mavlink" / name)


def collect_field_command(args) -> int:
    import tomli_w
    from cpf.run_command import summary, write_outputs, writer
    from sil.results.outputs import MARKER, write_status
    from sil.runner.field_collect import choose_scenario, collect_field
    from sil.runner.field_sources import discover

    paths = list(args.paths)
    found = discover(paths)
    loaded, scenario, notes = choose_scenario(args.scenario, found)
    ids = sorted(v.id for v in loaded.scenario.vehicles)
    out = _out_dir(args.out, loaded, paths, found)
    print("cpf collect: found")
    for home, names in found.homes.items():
        print(f"  {home}: {', '.join(names)}")
    if missing_nodes(found, ids):
        print(f"  missing: {', '.join(missing_nodes(found, ids))}")
    for note in notes:
        print(f"cpf collect: note: {note}")
    tmp = out.parent / f".{out.name}.collecting-{os.getpid()}"
    made = [p for p in tmp.parents if not p.exists()]   # removed again on a refusal
    tmp.mkdir(parents=True)
    try:
        result, record = collect_field(loaded, found, writer(tmp, loaded), tmp / "router.jsonl")
        if record["ticks"] == 0:
            raise ConfigError("collect: no tick that every vehicle has rows for: nothing to merge")
        metrics = write_outputs(tmp, loaded, result,
                                SimpleNamespace(mode=record["mode"], no_plots=True))
        reported = sorted(int(i) for i, s in record["position_source"].items() if s == "reported")
        metrics.update(position_source=record["position_source"], gaps=record["gaps"],
                       timeseries_gaps=record["timeseries_gaps"],
                       sources=_sources(found, scenario, notes, record, ids))
        if reported:
            metrics["reported_positions"] = {
                "vehicles": reported,
                "note": "formation_error_*, pf_error_* and pf_distance_* use these vehicles' "
                        "reported positions (measured, with their noise; no sway), not truth; "
                        "saturation_fraction and the flight-controller records cover only the "
                        "plants that reported"}
        write_status(tmp, metrics)
        with (tmp / "scenario.resolved.toml").open("wb") as f:
            tomli_w.dump(loaded.resolved_dict(), f)
        (tmp / MARKER).write_text(f"made by cpf collect, pid {os.getpid()}\n")
        _copy_tlogs(found, ids, tmp)
        if not args.no_plots:
            _plots(tmp, loaded, result, metrics)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for p in made:
            try:
                p.rmdir()
            except OSError:
                break
        raise
    print(summary(out, metrics))
    for issue in record["issues"]:
        print(f"cpf collect: {issue}")
    if record["timeseries_gaps"]:
        spans = ", ".join(f"{a:g}-{b:g} s" for a, b in record["timeseries_gaps"][:5])
        print(f"cpf collect: the time series has no rows for t = {spans}"
              + (" ..." if len(record["timeseries_gaps"]) > 5 else ""))
    print(f"cpf: collected {metrics['sim_time_s']:g} s of sim time from {len(found.homes)} "
          f"node directories into {out} (status: {metrics['status']})")
    return 0


def _plots(out: Path, loaded, result, metrics: dict) -> None:
    """The figures ``cpf run`` makes, whatever the status (a partial run's included)."""
    from sil.figures.plot_links import plot_links, read_ledger
    from sil.figures.run_figures import write_plots
    write_plots(out, loaded, result.recorder.stats)
    if (out / "router.jsonl").exists():
        ledger, every = read_ledger(out / "router.jsonl")
        shown = "" if every == 1 else f" (every {every}th message shown)"
        plot_links(out / "plots" / "links.png", ledger,
                   f"{loaded.scenario.run.name}: link events{shown}",
                   duration_s=metrics["sim_time_s"])

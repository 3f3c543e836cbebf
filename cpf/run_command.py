"""``cpf run``: load and validate, simulate in the chosen mode, write the run directory."""
from __future__ import annotations

import math
import os
import signal
import sys

import tomli_w

from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.process import STOPS, redeliver_swallowed_stops, stop_requested
from runtime.run_end import check_runnable
from sil.runner.nodes import check_secret_files


def scenario_overrides(args) -> list[str]:
    extra = list(args.overrides)
    if args.seed is not None:
        extra.append(f"run.seed={args.seed}")
    if args.duration is not None:
        extra.append(f"run.duration_s={float(args.duration)!r}")
    return extra


def resolve_port_base(args, overrides: list[str]) -> list[str]:
    """Ports of a harness-started run: ``--port-base N``, the scenario's
    ``endpoints.base_port`` if the file (or a --set) fixes it, else free ones picked now
    (``auto``), so runs started side by side never collide. Field-like deployments
    (nodes started on their own) always use the configured ports."""
    if args.mode == "inprocess":
        return overrides
    if args.port_base is None:
        fixed = "base_port" in load_scenario(args.scenario, overrides).scenario.endpoints.model_fields_set
        if fixed:
            return overrides
        args.port_base = "auto"
    if args.port_base == "auto":
        from runtime.ports import free_port_base
        ids = [v.id for v in load_scenario(args.scenario, overrides).scenario.vehicles]
        return overrides + [f"endpoints.base_port={free_port_base(ids)}"]
    if not args.port_base.isdigit():
        raise ConfigError(f"--port-base {args.port_base!r}: expected a port number or 'auto'")
    return overrides + [f"endpoints.base_port={args.port_base}"]


def simulate(loaded, mode: str, out, show: bool, recorder, ledger=None):
    """Run in ``mode`` into ``recorder``; returns a SimResult. ``show``: a progress bar."""
    scn = loaded.scenario
    n = scn.run_ticks()   # a run until the path end: its cap (it may end earlier)
    if mode != "inprocess":
        from sil.runner.multiprocess import simulate_processes
        scenario_file = out / "scenario.resolved.toml"
        if not show:
            return simulate_processes(loaded, mode, out, scenario_file, recorder=recorder)
        from tqdm import tqdm
        with tqdm(total=n, unit="tick", desc=f"{scn.run.name} ({mode})", leave=False) as bar:
            def progress(state):   # sim time as ticks, messages, vehicles in trouble
                bar.update(max(0, state["tick"] - bar.n))
                trouble = [f"{v} failsafe ({c})" for v, c in sorted(state["failsafe"].items())]
                trouble += [f"vehicle-{v} lost" for v in state["lost"]]
                bar.set_postfix_str(f"msgs {state['delivered']}/{state['submitted']}"
                                    + (f"; {', '.join(trouble)}" if trouble else ""), refresh=False)
            return simulate_processes(loaded, mode, out, scenario_file, progress, recorder)
    from sil.runner.inprocess import simulate as simulate_inprocess
    if not show:
        return simulate_inprocess(loaded, recorder=recorder, ledger=ledger)
    from tqdm import tqdm
    with tqdm(total=n, unit="tick", desc=scn.run.name, leave=False) as bar:
        return simulate_inprocess(loaded, lambda k: bar.update(k - bar.n), recorder, ledger)


def run_command(args) -> int:
    """``cpf run`` (``_run``), leaving the caller's signal handling as it found it."""
    saved = {n: signal.getsignal(n) for n in (signal.SIGINT, signal.SIGTERM)}
    hook = sys.unraisablehook
    try:
        return _run(args)
    except KeyboardInterrupt:   # outside the run's own handling: loading, checks, outputs
        out = _STOP["out"]
        print("cpf: interrupted before the run started" if out is None else
              f"cpf: interrupted; what was written is in {out}",
              file=sys.stderr)
        return 128 + _STOP["signum"]
    finally:
        for n, handler in saved.items():
            signal.signal(n, handler)
        sys.unraisablehook = hook
        STOPS["signum"], STOPS["handled"] = None, False
        _STOP["signum"], _STOP["out"] = signal.SIGINT, None


def _run(args) -> int:
    """Exit status: 0 completed, 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM,
    1 failed; the run directory is written in every case, with metrics.json ``status``
    saying which."""
    from comms.channel import LedgerFile
    from sil.results.outputs import default_out_dir, prepare_out_dir, write_status

    _STOP["signum"] = signal.SIGINT
    signal.signal(signal.SIGTERM, _interrupt)   # a SIGTERM ends the run as Ctrl-C does
    signal.signal(signal.SIGINT, _interrupt)
    redeliver_swallowed_stops()   # a stop that lands in a callback is asked again
    if getattr(args, "supervised", False):
        from runtime.process import Stopped, die_with_parent
        try:
            die_with_parent()   # the kernel's SIGTERM when the sweep dies: as Ctrl-C
        except Stopped as exc:
            return exc.exit_code
    loaded = load_scenario(args.scenario, resolve_port_base(args, scenario_overrides(args)))
    scn = loaded.scenario
    check_runnable(scn, args.mode)
    check_secret_files(loaded)   # keys and credentials: exit 2 before anything is written
    out = prepare_out_dir(args.out if args.out is not None else default_out_dir(loaded),
                          args.overwrite)
    _STOP["out"] = out
    show = not args.quiet and sys.stderr.isatty()
    if show and args.mode != "inprocess":
        print(f"cpf: running {scn.run.name} in {args.mode} mode "
              f"({1 + 2 * len(scn.vehicles)} processes)...", file=sys.stderr)
    from sil.results.run_writer import uninterrupted
    error, held = None, {}
    try:
        with uninterrupted():   # a Ctrl-C in the set-up lands after it, in this try
            with (out / "scenario.resolved.toml").open("wb") as f:
                tomli_w.dump(loaded.resolved_dict(), f)
            write_status(out, {"status": "running", "pid": os.getpid(), "mode": args.mode,
                               "seed": scn.run.seed})   # stays so only if this process is killed
            rec = writer(out, loaded)
            # in-process the ledger streams from here (multi-process: the router writes it)
            ledger = LedgerFile(out / "router.jsonl") if args.mode == "inprocess" else None
        result = simulate(loaded, args.mode, out, show, rec, ledger and ledger.write)
    except KeyboardInterrupt:   # the clean-up is bounded: no second signal breaks it
        held = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        result = salvage(loaded, args.mode, out, "interrupted", rec)
    except RuntimeError as exc:      # a child failed, or the run did not start or end
        error = exc
        result = salvage(loaded, args.mode, out, "failed: " + str(exc).splitlines()[0], rec)
    if ledger is not None:
        if result.channel is not None:
            ledger.write(result.channel.take_settled(math.inf))
        ledger.close()
    metrics = write_outputs(out, loaded, result, args)
    for signum, handler in held.items():
        signal.signal(signum, handler)
    if result.status == "interrupted":
        print(f"cpf: interrupted at sim time {metrics['sim_time_s']:g} s; every process it "
              f"started has been stopped; what was recorded is in {out}", file=sys.stderr)
        return 128 + _STOP["signum"]
    if error is None and result.status.startswith("failed"):
        error = result.status.removeprefix("failed: ")
    if error is not None:
        print(f"cpf: error: {error}\ncpf: what was recorded is in {out}", file=sys.stderr)
        return 1
    warning = cap_warning(loaded, metrics)
    if warning:
        print(warning, file=sys.stderr)
    if not args.quiet:
        print(summary(out, metrics))
    return 0


def cap_warning(loaded, metrics: dict) -> str | None:
    """A run until the path end that stopped at its cap is completed, but says so,
    naming the vehicles whose targets did not reach the end."""
    end = metrics.get("end") or {}
    if end.get("reason") != "cap":
        return None
    scn = loaded.scenario
    missing = end.get("not_arrived", [])
    who = (f"the targets of vehicles {missing} did not reach the end of the path "
           f"(gamma < {scn.path_length_m():.1f} m)") if missing else \
        "every target arrived, but too late for the run to end before the cap"
    return (f"cpf: warning: the run stopped at its cap, run.max_duration_s = "
            f"{scn.max_duration_s():g} s: {who}; raise run.max_duration_s, or look at the "
            "current and the vehicles' speed")


# what interrupted the run (its exit status is 128 + it), and its directory once made
_STOP = {"signum": signal.SIGINT, "out": None}


def _interrupt(signum, frame):
    """SIGTERM as Ctrl-C, once: a second one (a supervised run gets one more each time a
    thread of its dead parent goes, PR_SET_PDEATHSIG) must not break the clean-up
    (runtime/process.py ``stop_requested``; a first one swallowed by a callback is
    asked again)."""
    if not stop_requested(signum):
        return
    _STOP["signum"] = signum
    raise KeyboardInterrupt


def writer(out, loaded):
    """The streaming recorder of a run at ``out`` (sil/results/run_writer.py)."""
    from sil.results.run_writer import RunWriter
    scn = loaded.scenario
    return RunWriter(out, loaded, scn.run_ticks())


def salvage(loaded, mode: str, out, status: str, rec):
    """The SimResult of a run that did not complete: whatever its processes wrote,
    merged into ``rec`` (an in-process run's rows are in ``rec`` already)."""
    from sil.runner.inprocess import SimResult
    if mode != "inprocess":
        from sil.runner.multiprocess import collect
        try:
            return collect(loaded, mode, out, status, rec)
        except (OSError, ValueError, KeyError):   # a process left nothing readable
            pass
    return SimResult(rec, 0.0, rec.whole_ticks(len(loaded.scenario.vehicles)) /
                     loaded.scenario.run.control_rate_hz, 0, 0, status=status)


def write_outputs(out, loaded, result, args) -> dict:
    """Finish the streamed timeseries and estimates; ledger, metrics (with status) and
    plots of ``result``."""
    from sil.figures.run_figures import write_plots
    from sil.results.outputs import run_metrics, write_status
    base = {"status": result.status, "sim_time_s": result.sim_time_s, "mode": args.mode,
            "seed": loaded.scenario.run.seed}
    reductions = result.recorder.finish()
    if not reductions:
        write_status(out, base)
        return base
    metrics = run_metrics(loaded, reductions, mode=args.mode, wall_time_s=result.wall_time_s,
                          sim_time_s=result.sim_time_s, saturated_steps=result.saturated_steps,
                          plant_steps=result.plant_steps)
    metrics.update(result.message_counts)
    metrics.update(result.extra)
    metrics.update(base)
    write_status(out, metrics)
    if not args.no_plots and result.status == "completed":
        write_plots(out, loaded, result.recorder.stats)
        from sil.figures.plot_links import plot_links, read_ledger
        ledger, every = read_ledger(out / "router.jsonl")
        shown = "" if every == 1 else f" (every {every}th message shown)"
        plot_links(out / "plots" / "links.png", ledger,
                   f"{loaded.scenario.run.name}: link events{shown}",
                   duration_s=result.sim_time_s)   # the actual end, either kind of run
    return metrics


def summary(out, m) -> str:
    keys = ("formation_error_rms_m", "formation_error_final_m", "pf_error_final_m",
            "pf_distance_sum_rms_m", "coordination_error_final", "current_error_final_mps",
            "broadcasts_total", "saturation_fraction", "realtime_factor")
    lines = [f"run directory: {out}"]
    lines += [f"  {k:28s} {m[k]:.4g}" if isinstance(m[k], float) else f"  {k:28s} {m[k]}"
              for k in keys]
    return "\n".join(lines)

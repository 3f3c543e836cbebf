"""The ``cpf`` command line: ``cpf run SCENARIO``, ``cpf sweep``, ``cpf overlay RUN_DIR...``,
``cpf collect RUN_DIR``, and the field nodes on their own (``cpf plant``, ``cpf autopilot``,
``cpf router``).

Exit status: 0 success, 2 bad input (config, arguments, output directory),
1 a failure while running, 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM.

Only light modules are imported before ``main`` runs: started as a command (``cpf``,
``python -m cpf.cli``), a stop request that comes while the rest loads ends the process
at once with 128 + the signal's number (``_stop_quietly``); each command then installs
its own handlers.
"""
from __future__ import annotations

import _signal   # the C module: no import time before the quiet handlers are in place
import os        # loaded by the interpreter's start-up already

_EARLY = {"installed": False}   # the quiet start-up handlers are in place (a command's run)


def _exit_quietly(signum, frame):
    # nothing is written yet, and an exception raised here could land inside a native
    # module's initialisation (seen: zenoh's): leave at once
    os._exit(128 + signum)


def _stop_quietly() -> None:
    """Until a command installs its own: SIGINT, SIGTERM end the process with 128 + signum."""
    _signal.signal(_signal.SIGINT, _exit_quietly)
    _signal.signal(_signal.SIGTERM, _exit_quietly)
    _EARLY["installed"] = True


if __name__ == "__main__":   # python -m cpf.cli: quiet from the first line on
    _stop_quietly()

import argparse  # noqa: E402 - after the quiet handlers
import signal  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from runtime.errors import ConfigError  # noqa: E402

EXAMPLES = """\
examples:
  cpf run configs/paper/strategy2-event.toml
  cpf run configs/paper/strategy1-event.toml --seed 2 --out runs/s1-seed2
  cpf run configs/paper/strategy2-event.toml --duration 60 --set coordination.epsilon2_m=0.5
  cpf run configs/paper/strategy2-event.toml --set run.max_duration_s=700   # until the path end
  cpf overlay runs/strategy1-event-seed1 runs/strategy2-event-seed1 --out s1-vs-s2.png
"""

OVERLAY_EXAMPLES = """\
examples:
  cpf run configs/paper/strategy1-event.toml --mode inprocess --out runs/s1
  cpf run configs/paper/strategy2-event.toml --mode inprocess --out runs/s2
  cpf overlay runs/s1 runs/s2 --out s1-vs-s2.png --labels "Strategy I,Strategy II"
  cpf overlay runs/s2 runs/s2-continuous --out event-vs-continuous.pdf
"""

SWEEP_EXAMPLES = """\
examples:
  cpf sweep configs/paper/strategy2-event.toml --seeds 1-100
  cpf sweep configs/paper/strategy2-event.toml --seeds 1-20 \\
      --grid coordination.epsilon2_m=0.1,0.5,1 --grid coordination.mode=event,periodic
  cpf sweep --file study.toml --jobs 2 --out runs/study
  cpf sweep configs/paper/strategy2-event.toml --seeds 1-100 --scheduler tcp://scheduler-host:8786

Each run is a 'cpf run' in a subprocess, written to OUT/runs/<run-id> (id: the setting's
overrides and the seed, e.g. coordination.epsilon2_m=0.5-seed7); OUT/summary.csv has one
row per run, OUT/plots/ a box plot per main metric (one box per setting). Run it again
to resume: completed runs with the same spec are kept, the others are redone.
A sweep file (TOML): scenario (relative to the file), mode, seeds, duration_s, set
(a table of overrides for every run), [grid] (key = [values]) and [[points]] (override
sets, each combined with every grid point).
With --scheduler, every Dask worker needs this package installed (pip install
'cpf-sil[dask]', or the repository on its path); files go to and from the workers as
bytes, no shared file system is needed.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cpf",
        description="Cooperative path following of underactuated marine vehicles "
                    "(Vanni, Aguiar & Pascoal): autopilot, observer, coordinator and a "
                    "software-in-the-loop harness.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    run = sub.add_parser(
        "run", help="run a scenario and write its run directory",
        description="Run a scenario file and write a run directory: metrics.json,\n"
                    "timeseries.csv, scenario.resolved.toml and plots/ (the paper's Figs. 3-5).\n"
                    "Nothing is written if the scenario, or a file it names (base,\n"
                    "vehicle, signing key or Zenoh credential files), is invalid.\n\n"
                    "How a run ends: after run.duration_s (or --duration) if it is given;\n"
                    "otherwise once every vehicle's virtual target has reached the end of the\n"
                    "path (gamma >= the centre path's length; plus the router's lookahead in\n"
                    "ticks), at most run.max_duration_s (default: twice the path at\n"
                    "path.speed_mps), with a warning naming the vehicles that did not get there.\n"
                    "metrics.json 'end' says which: reason duration, path_end or cap.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("scenario", type=Path, help="scenario TOML file (see configs/paper/)")
    run.add_argument("--mode", choices=["lockstep", "realtime", "inprocess"], default="lockstep",
                     help="lockstep (default): router, plants and autopilots as separate "
                          "processes over Zenoh and MAVLink, sim time as fast as they go, "
                          "deterministic; realtime: the same processes on the wall clock; "
                          "inprocess: every node in this process with in-memory transports")
    run.add_argument("--port-base", default=None, metavar="N|auto",
                     help="ports of the run's processes: N, or auto (free ones picked now, so "
                          "parallel runs never collide); default: endpoints.base_port if the "
                          "scenario sets it, else auto")
    run.add_argument("--out", type=Path, default=None,
                     help="run directory (default: runs/<name>-seed<N>, never overwritten)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace --out if it exists and is not empty")
    run.add_argument("--seed", type=int, default=None, help="override run.seed")
    run.add_argument("--duration", type=float, default=None, metavar="S",
                     help="a fixed duration [s]: overrides run.duration_s, and replaces a "
                          "run until the path end (run.max_duration_s)")
    run.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE",
                     help="override any scenario key, e.g. --set outer_loop.k_x_mps=0.4 "
                          "(repeatable; list items by index: vehicles.0.lane_offset_m=5)")
    run.add_argument("--no-plots", action="store_true", help="skip plots/ (faster)")
    run.add_argument("--quiet", action="store_true", help="no progress display or summary")
    # started by a sweep: end as on Ctrl-C when the parent dies (no run outlives its sweep)
    run.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)
    add_sweep_parser(sub)
    col = sub.add_parser(
        "collect", help="merge a field run's node directories (or finish a killed cpf run's)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Two modes.\n\n"
                    "cpf collect PATH [PATH ...] [--scenario S.toml] [--out DIR]: a field run,\n"
                    "whose nodes were started by hand (cpf router | plant | autopilot --run-dir D),\n"
                    "each on its host. PATHs are the node directories, copied together from the\n"
                    "hosts, or one directory holding them (one level down). It names the nodes it\n"
                    "finds per directory and merges them into a new run directory (default\n"
                    "runs/<name>-collected; an existing one is never overwritten): metrics.json,\n"
                    "timeseries.csv, estimates.csv, router.jsonl, the tlogs and plots, as cpf run\n"
                    "makes them, and metrics.json 'sources' (directories, nodes, missing ones).\n"
                    "The scenario is --scenario, or the scenario.resolved.toml the nodes wrote.\n"
                    "A missing or dead node, a restart's gap, a killed router: merged as far as\n"
                    "the rows go, named in 'status' (partial: ...) and printed; a vehicle without\n"
                    "plant truth (a real boat) is placed where its tlog says it reported it was\n"
                    "('position_source'). The inputs are only read; a refusal (exit 2: a bad or\n"
                    "foreign file, two runs mixed) writes nothing.\n\n"
                    "cpf collect RUN_DIR: a lockstep or real-time run whose 'cpf run' was killed\n"
                    "(SIGKILL) leaves its processes' rows in RUN_DIR/raw/ and metrics.json saying\n"
                    "'running'. This merges them in place as 'cpf run' would have: timeseries.csv,\n"
                    "estimates.csv and metrics.json with status 'failed: cpf run was killed ...'.\n"
                    "Anything else (a finished run, one still running, an in-process run) is\n"
                    "refused with exit 2.")
    col.add_argument("paths", type=Path, nargs="+", metavar="PATH",
                     help="node directories of a field run, or one directory holding them; "
                          "or the RUN_DIR (--out) of a killed cpf run")
    col.add_argument("--scenario", type=Path, default=None,
                     help="the field run's scenario (default: the scenario.resolved.toml its "
                          "nodes wrote)")
    col.add_argument("--out", type=Path, default=None,
                     help="the run directory to make (default runs/<name>-collected)")
    col.add_argument("--no-plots", action="store_true", help="skip the figures")
    ov = sub.add_parser(
        "overlay", help="overlay finished runs on one figure (the paper's Figs. 3-4)",
        description="Draw two or more completed run directories on one figure, as the paper's\n"
                    "Figs. 3-4 compare Strategy I with Strategy II: the trajectories of every\n"
                    "run on one map (formation snapshots every 60 s in lane order), and against\n"
                    "time the fleet-mean formation error and the sum of vehicle-to-target\n"
                    "distances with its floor n*|delta|. Reads each run's scenario.resolved.toml,\n"
                    "metrics.json and timeseries.csv (in chunks, decimated to <= 10000 ticks).\n"
                    "A missing or unfinished run directory is an error (exit 2).",
        epilog=OVERLAY_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ov.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR",
                    help="run directories written by 'cpf run' (two or more)")
    ov.add_argument("--out", type=Path, required=True, metavar="FILE",
                    help="figure to write (.png, .pdf or .svg; replaced if it exists)")
    ov.add_argument("--labels", default=None, metavar="A,B,...",
                    help="legend label per run, comma-separated, in RUN_DIR order "
                         "(default: scenario name, strategy, coordination mode, messages)")
    ov.add_argument("--title", default="", help="figure title (default: the run names)")
    from sil.runner.nodes import add_node_parsers
    add_node_parsers(sub)
    from cpf.keys_command import add_keys_parser   # cpf keys: a deployment's secrets
    add_keys_parser(sub)
    return parser


def add_sweep_parser(sub) -> None:
    sweep = sub.add_parser(
        "sweep", help="run a scenario for many seeds and settings (local pool or Dask)",
        description="Monte Carlo sweep: settings (a --grid and/or the override sets of a "
                    "sweep file) x --seeds, each run a 'cpf run' subprocess. Everything is "
                    "validated before any run starts (bad input: exit 2, nothing run).",
        epilog=SWEEP_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sweep.add_argument("scenario", type=Path, nargs="?", help="scenario TOML file")
    sweep.add_argument("--file", type=Path, default=None,
                       help="sweep file (TOML); --seeds, --mode, --duration given here replace "
                            "its values, --set and --grid add to them")
    sweep.add_argument("--seeds", default=None, metavar="A-B[,C,...]",
                       help="seeds, e.g. 1-100 or 1,2,5 (at most 10000 runs in all)")
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                       help="a scenario key and its values; several --grid make every "
                            "combination (commas inside [...] belong to the value)")
    sweep.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a scenario key in every run")
    sweep.add_argument("--mode", choices=["inprocess", "lockstep"], default=None,
                       help="mode of every run (default inprocess; lockstep runs pick free "
                            "ports, so they can run side by side)")
    sweep.add_argument("--duration", type=float, default=None, metavar="S",
                       help="run.duration_s of every run [s]")
    sweep.add_argument("--jobs", type=int, default=None, metavar="N",
                       help="runs at once on this machine (default: the number of cores); "
                            "ignored with --scheduler (the cluster's threads decide)")
    sweep.add_argument("--out", type=Path, default=None,
                       help="sweep directory (default runs/sweep-<scenario name or file "
                            "stem>); an existing one is resumed")
    sweep.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run on this Dask scheduler (e.g. tcp://host:8786) instead of "
                            "locally; workers need this package installed")
    sweep.add_argument("--connect-timeout", type=float, default=None, metavar="S",
                       help="how long to try to reach --scheduler (default 10 s)")
    sweep.add_argument("--run-timeout", type=float, default=None, metavar="S",
                       help="stop a run that takes longer (wall clock) and record it failed")
    sweep.add_argument("--run-plots", action="store_true",
                       help="also each run's own plots/ (slower; the sweep's plots are always made)")
    sweep.add_argument("--quiet", action="store_true", help="no progress display or digest")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()   # loads the node modules
    args = parser.parse_args(argv)   # writes nothing, starts nothing: still quiet
    if _EARLY["installed"]:   # the commands' own handling from here on
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        _EARLY["installed"] = False
    if args.command is None:
        parser.print_help()
        return 2
    try:
        if args.command == "run":
            from cpf.run_command import run_command
            return run_command(args)
        if args.command == "sweep":
            from cpf.sweep_command import sweep_command
            return sweep_command(args)
        if args.command == "keys":
            from cpf.keys_command import keys_command
            return keys_command(args)
        if args.command == "collect":
            from cpf.collect_command import collect_command
            return collect_command(args)
        if args.command == "overlay":
            from sil.figures.overlay import overlay
            labels = None if args.labels is None else [x.strip() for x in args.labels.split(",")]
            print(overlay(args.run_dirs, args.out, labels, args.title))
            return 0
        from sil.runner.nodes import node_command
        return node_command(args)
    except ConfigError as exc:
        print(f"cpf: error: {exc}", file=sys.stderr)
        return 2
    except FileExistsError as exc:
        print(f"cpf: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cpf: interrupted; every process it started has been stopped", file=sys.stderr)
        return 130
    except RuntimeError as exc:  # a child process failed, or a run did not start or end
        print(f"cpf: error: {exc}", file=sys.stderr)
        return 1
    return 2


def console() -> int:
    """The ``cpf`` command (pyproject.toml's entry point)."""
    _stop_quietly()
    return main()


if __name__ == "__main__":
    sys.exit(main())

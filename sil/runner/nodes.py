"""``cpf plant | autopilot | router``: one node process, standalone or under the harness.

The node sub-commands are defined here, below the command line, so that the harness's
forked children (sil/runner/spawn.py) run them without importing ``cpf``."""
from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from comms.link_signing import check_key_files
from comms.zenoh_auth import check_credentials
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.files import path_inside
from runtime.node_io import Stalled
from runtime.process import Stopped, die_with_parent, install_stop_handlers


def node_command(args) -> int:
    """Exit status: 0 done, 2 bad input (nothing started, nothing written: the scenario,
    its files, keys and credentials are checked first), 1 a failure while running,
    130 or 143 stopped by SIGINT or SIGTERM (at any instant, the scenario's loading
    included; a supervised node ignores SIGINT and waits for the harness's SIGTERM)."""
    install_stop_handlers()
    try:
        if args.supervised:
            # Ctrl-C reaches the whole process group; the harness answers it by stopping
            # its children in order, so they ignore SIGINT and wait for its SIGTERM.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            die_with_parent()
        loaded = load_scenario(args.scenario, args.overrides)
        run_dir = args.run_dir or path_inside(Path("runs"), f"{loaded.scenario.run.name}-field",
                                              "run directory", "--run-dir")
        loaded.scenario.check_mode(args.mode)
        ids = {v.id for v in loaded.scenario.vehicles}
        if args.command != "router" and args.vehicle not in ids:
            print(f"cpf {args.command}: error: --vehicle {args.vehicle} is not in the scenario "
                  f"(vehicles: {sorted(ids)})", file=sys.stderr)
            return 2
        check_secret_files(loaded, args.command, getattr(args, "vehicle", None))
        run_dir.mkdir(parents=True, exist_ok=True)
        write_resolved_scenario(loaded, run_dir)
        profile_dir = os.environ.get("CPF_PROFILE_DIR")  # developer aid: cProfile each node
        if not profile_dir:
            return _run_node(args, loaded, run_dir)
        import cProfile
        name = args.command + (f"-{args.vehicle}" if args.command != "router" else "")
        prof = cProfile.Profile()
        prof.enable()
        try:
            return _run_node(args, loaded, run_dir)
        finally:
            prof.disable()
            prof.dump_stats(Path(profile_dir) / f"{name}.prof")
    except Stopped as why:
        print(f"cpf {args.command}: stopped ({why})", file=sys.stderr)
        return why.exit_code
    except (Stalled, OSError, RuntimeError) as exc:  # a peer gone, a port taken, no router
        print(f"cpf {args.command}: error: {exc}", file=sys.stderr)
        return 1


def write_resolved_scenario(loaded, run_dir: Path) -> None:
    """``<run_dir>/scenario.resolved.toml``, what ``cpf collect`` reads the run from,
    only if absent (``cpf run`` wrote it already; a restarted node, or another node of
    this run directory, may have): made whole under another name, then linked in."""
    import tomli_w
    target = Path(run_dir) / "scenario.resolved.toml"
    if target.exists():
        return
    tmp = target.with_name(f".scenario.resolved.toml.{os.getpid()}")
    try:
        tmp.write_bytes(tomli_w.dumps(loaded.resolved_dict()).encode())
        try:
            os.link(tmp, target)   # fails if another node was first: its file stays
        except FileExistsError:
            pass
        except OSError:            # a file system without hard links
            if not target.exists():
                os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def check_secret_files(loaded, role: str | None = None, vehicle: int | None = None) -> None:
    """The signing key files and Zenoh credentials the processes of ``role`` ("plant",
    "autopilot", "router"; None: every process of a run) will read, checked now under
    the file rules: ConfigError (exit 2) before any process starts or anything is written."""
    if role != "router":        # the router signs no MAVLink link
        check_key_files(loaded, vehicle)
    check_credentials(loaded, role, vehicle)


def _run_node(args, loaded, run_dir) -> int:
    """The role's node, through its life cycle (runtime/node.py)."""
    if args.command == "plant":
        from sil.vehicle.process import PlantProcess
        node = PlantProcess(loaded, args.vehicle, run_dir, args.mode)
    elif args.command == "autopilot":
        from autopilot.process import AutopilotProcess
        node = AutopilotProcess(loaded, args.vehicle, run_dir, args.mode)
    else:
        from comms.router_process import RouterProcess
        node = RouterProcess(loaded, run_dir, args.mode)
    return node.run(args.mode)


def add_node_parsers(sub) -> None:
    """The ``plant``, ``autopilot`` and ``router`` sub-commands, on ``sub`` (argparse)."""
    for role, text in (("plant", "a vehicle's SIL plant (dynamics, inner loop, sensors) "
                                 "answering over MAVLink"),
                       ("autopilot", "a vehicle's CPF autopilot (observer, outer loop, "
                                     "coordinator) over MAVLink and Zenoh"),
                       ("router", "the fleet's gamma-message router (Zenoh router mode, "
                                  "channel model, ledger)")):
        node = sub.add_parser(role, help=f"run {text}",
                              description=f"Run {text} on its own, with endpoints from the "
                                          "scenario file (field-like deployment: start every "
                                          "process from the same file, on one host or several).")
        node.add_argument("--scenario", type=Path, required=True, help="scenario TOML file")
        if role != "router":
            node.add_argument("--vehicle", type=int, required=True, help="vehicle id")
        node.add_argument("--mode", choices=["lockstep", "realtime"], default="realtime",
                          help="realtime (default): wall clock; lockstep: as fast as the "
                               "peers answer, deterministic")
        node.add_argument("--run-dir", type=Path, default=None,
                          help="where to write logs, tlogs and raw results "
                               "(default: runs/<name>-field)")
        node.add_argument("--set", dest="overrides", action="append", default=[],
                          metavar="KEY=VALUE", help="override a scenario key (repeatable)")
        node.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)


def main(argv: list[str]) -> int:
    """``argv`` = ROLE and its arguments, as after ``cpf``: a forked node's entry."""
    parser = argparse.ArgumentParser(prog="cpf")
    add_node_parsers(parser.add_subparsers(dest="command", metavar="COMMAND"))
    try:
        return node_command(parser.parse_args(argv))
    except ConfigError as exc:
        print(f"cpf: error: {exc}", file=sys.stderr)
        return 2

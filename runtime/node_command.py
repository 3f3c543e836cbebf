"""``cpf plant | autopilot | router``: one node process, standalone or under the harness."""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from runtime.config import load_scenario
from runtime.node_io import Stalled
from runtime.process import Stopped, die_with_parent, install_stop_handlers


def node_command(args) -> int:
    install_stop_handlers()
    if args.supervised:
        # Ctrl-C reaches the whole process group; the harness answers it by stopping
        # its children in order, so they ignore SIGINT and wait for its SIGTERM.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        die_with_parent()
    loaded = load_scenario(args.scenario, args.overrides)
    run_dir = args.run_dir or Path("runs") / f"{loaded.scenario.run.name}-field"
    run_dir.mkdir(parents=True, exist_ok=True)
    loaded.scenario.check_mode(args.mode)
    ids = {v.id for v in loaded.scenario.vehicles}
    if args.command != "router" and args.vehicle not in ids:
        print(f"cpf {args.command}: error: --vehicle {args.vehicle} is not in the scenario "
              f"(vehicles: {sorted(ids)})", file=sys.stderr)
        return 2
    profile_dir = os.environ.get("CPF_PROFILE_DIR")  # developer aid: cProfile each node
    if profile_dir:
        import cProfile
        name = args.command + (f"-{args.vehicle}" if args.command != "router" else "")
        prof = cProfile.Profile()
        prof.enable()
        try:
            return _dispatch(args, loaded, run_dir)
        finally:
            prof.disable()
            prof.dump_stats(Path(profile_dir) / f"{name}.prof")
    return _dispatch(args, loaded, run_dir)


def _dispatch(args, loaded, run_dir) -> int:
    try:
        if args.command == "plant":
            from sil.plant_process import main
            return main(loaded, args.vehicle, args.mode, run_dir)
        if args.command == "autopilot":
            from autopilot.process import main
            return main(loaded, args.vehicle, args.mode, run_dir)
        from comms.router_process import main
        return main(loaded, args.mode, run_dir)
    except Stopped as why:
        print(f"cpf {args.command}: stopped ({why})", file=sys.stderr)
        return 143
    except (Stalled, OSError, RuntimeError) as exc:  # a peer gone, a port taken, no router
        print(f"cpf {args.command}: error: {exc}", file=sys.stderr)
        return 1

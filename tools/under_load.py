"""Run a command on a loaded machine: one busy process per core beside it.

    python tools/under_load.py [--busy N] [--timeout S] -- COMMAND [ARG...]

A start-up race (a signal that lands in an import, a socket bound a moment late, a peer
that answers after a deadline) hides on an idle machine and shows on a loaded one; CI
(.ci/run) runs the start-up and stop tests a second time this way (`pytest -m startup`).
Each busy process spins in a loop at the command's own priority, so the command's
processes compete for every core as they would beside a sweep or a build. The busy
processes are started before the command and stopped when it ends, however it ends
(its exit status is this tool's; 124 if it ran past --timeout, which stops it). A
SIGTERM to this tool stops the command and the busy processes (exit 143); a busy
process whose tool is gone (SIGKILL) ends with it.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from runtime.process import Stopped, die_with_parent  # noqa: E402

STOP_GRACE_S = 10.0   # the command's own clean-up after a SIGTERM, before SIGKILL


def _spin() -> None:   # a busy process: no I/O, no memory, just the core
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # a Ctrl-C is the command's to handle
    try:
        die_with_parent()   # SIGTERM from the kernel when the tool goes, however it goes
    except Stopped:
        return
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0x7FFFFFFF


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--busy", type=int, default=os.cpu_count() or 1, metavar="N",
                        help="busy processes (default: one per core, %(default)s here)")
    parser.add_argument("--timeout", type=float, default=1800.0, metavar="S",
                        help="stop the command after S seconds of wall time (default %(default)g)")
    parser.add_argument("command", nargs=argparse.REMAINDER,
                        help="the command to run, after --")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (put it after --)")
    if not 0 <= args.busy <= 256:
        parser.error(f"--busy {args.busy}: expected 0..256")
    if not args.timeout > 0:
        parser.error(f"--timeout {args.timeout}: expected > 0")
    ctx = multiprocessing.get_context("spawn")   # nothing of this process's state copied
    busy = [ctx.Process(target=_spin, daemon=True) for _ in range(args.busy)]
    for p in busy:
        p.start()
    proc = None
    signal.signal(signal.SIGTERM, _exit_on_sigterm)   # so that the finally below runs
    try:
        proc = subprocess.Popen(command)
        try:
            return proc.wait(timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(f"under_load: {command[0]} ran past {args.timeout:g} s; stopping it",
                  file=sys.stderr)
            return 124
        except KeyboardInterrupt:   # the command got the Ctrl-C too: let it finish
            try:
                return proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                return 130
    finally:
        if proc is not None and proc.poll() is None:   # past its time, or we were stopped
            _stop(proc)
        for p in busy:
            p.kill()
        for p in busy:
            p.join(timeout=5.0)


def _exit_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM, STOP_GRACE_S for the command's own clean-up, then SIGKILL."""
    proc.terminate()
    try:
        proc.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


if __name__ == "__main__":
    sys.exit(main())

"""Run a command on a loaded machine: one busy process per core beside it.

    python tools/under_load.py [--busy N] [--timeout S] -- COMMAND [ARG...]

A start-up race (a signal that lands in an import, a socket bound a moment late, a peer
that answers after a deadline) hides on an idle machine and shows on a loaded one; CI
(.ci/run) runs the start-up and stop tests a second time this way (`pytest -m startup`).
Each busy process spins in a loop at the command's own priority, so the command's
processes compete for every core as they would beside a sweep or a build. The busy
processes are started before the command and stopped when it ends, however it ends
(its exit status is this tool's; 124 if it ran past --timeout, which stops it).
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import subprocess
import sys

STOP_GRACE_S = 10.0   # the command's own clean-up after a SIGTERM, before SIGKILL


def _spin() -> None:   # a busy process: no I/O, no memory, just the core
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # a Ctrl-C is the command's to handle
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
    try:
        proc = subprocess.Popen(command)
        try:
            return proc.wait(timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(f"under_load: {command[0]} ran past {args.timeout:g} s; stopping it",
                  file=sys.stderr)
            proc.terminate()
            try:
                proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            return 124
        except KeyboardInterrupt:   # the command got the Ctrl-C too: let it finish
            try:
                return proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                return 130
    finally:
        for p in busy:
            p.kill()
        for p in busy:
            p.join(timeout=5.0)


if __name__ == "__main__":
    sys.exit(main())

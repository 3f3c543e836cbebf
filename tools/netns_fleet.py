"""A fleet across Linux network namespaces, one host: the field deployment rehearsed.

    python tools/netns_fleet.py --scenario configs/paper/strategy2-event.toml \\
        --boats 3 --duration 60 --cut 2@15+15 --out /tmp/netns-run

builds a bridge and one namespace per host (``shore``, ``boat1`` ... ``boatN`` and,
with ``--gcs``, ``gcs``), each with a veth on the bridge and an address on a private
/24 (10.77.<random>.0/24: shore .1, boat i .(10 + i), gcs .100), loopback up; then
starts ``cpf router`` in the shore namespace and ``cpf plant`` + ``cpf autopilot`` in
each boat's (both on the boat's loopback, as on a companion computer), cuts links
(``ip link set dev cpf0 down`` inside a boat's namespace, and up again) and kills and
restarts nodes on a schedule, and at the end prints what every node said and how it
exited. ``--cut 2@15+15`` cuts boat 2's link 15 s after the start, for 15 s;
``--kill router@20 --restart router@25`` SIGKILLs the router and starts it again.

The harness (namespaces, nodes, cuts, cleanup) is tools/netns_harness.py.

Standard library only; needs root and iproute2 (``ip``). ``tc netem`` is not used.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from netns_harness import NetnsFleet, namespaces_available  # noqa: E402


# system calls a thread idles in: futex, epoll_wait, nanosleep, poll, select, pselect6,
# ppoll, clock_nanosleep, wait4, rt_sigtimedwait, read (a pipe), recvfrom/recvmsg (UDP)
IDLE_SYSCALLS = {202, 232, 35, 7, 23, 270, 271, 230, 61, 128, 0, 45, 47, 281}


def sample_syscalls(fleet: NetnsFleet, name: str, path: Path, stop: threading.Event,
                    every_s: float = 0.25) -> None:
    """Until ``stop``: every ``every_s``, append to ``path`` each thread of node ``name``
    that is in a system call not in IDLE_SYSCALLS (read from /proc/<pid>/task/*/syscall
    and wchan, which does not stop the process as a debugger's attach would: attaching
    interrupts a blocked system call and hides what it measures)."""
    with path.open("a") as out:
        while not stop.wait(every_s):
            pid = fleet.nodes[name].pid
            if pid is None or not fleet.nodes[name].alive():
                continue
            t = time.monotonic() - fleet.t0
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                base = f"/proc/{pid}/task/{tid}/"
                try:
                    call = open(base + "syscall").read().split()
                    comm = open(base + "comm").read().strip()
                    wchan = open(base + "wchan").read().strip()
                except OSError:
                    continue
                if call and call[0].isdigit() and int(call[0]) not in IDLE_SYSCALLS:
                    out.write(f"{t:8.2f} {tid} {comm} syscall={call[0]} arg0={call[1]} "
                              f"wchan={wchan}\n")
                    out.flush()


# ---- the command line: one scheduled run --------------------------------------------------

def _at(spec: str, what: str) -> tuple[str, float, float | None]:
    """``TARGET@T`` or ``TARGET@T+D`` -> (target, t, d)."""
    try:
        target, when = spec.split("@")
        t, _, d = when.partition("+")
        return target, float(t), float(d) if d else None
    except ValueError:
        raise SystemExit(f"netns_fleet: {what} {spec!r}: expected TARGET@T[+D]") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, required=True, help="scenario TOML file")
    ap.add_argument("--boats", type=int, default=3, help="boats 1..N (default 3), one namespace each")
    ap.add_argument("--duration", type=float, default=None, help="run.duration_s (real time)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, for every node (repeatable)")
    ap.add_argument("--cut", action="append", default=[], metavar="I@T+D",
                    help="cut boat I's link at T s for D s (repeatable)")
    ap.add_argument("--kill", action="append", default=[], metavar="NODE@T",
                    help="SIGKILL node NODE (router, plant-2, autopilot-2) at T s")
    ap.add_argument("--restart", action="append", default=[], metavar="NODE@T",
                    help="start node NODE again at T s")
    ap.add_argument("--dump", action="append", default=[], metavar="NODE@T",
                    help="py-spy dump of NODE's threads at T s (py-spy must be installed; "
                         "its attach interrupts a blocked system call, which may end the "
                         "very stall being looked at: --sample does not)")
    ap.add_argument("--sample", action="append", default=[], metavar="NODE",
                    help="every 0.25 s, note NODE's threads that are in a system call other "
                         "than an idle wait (from /proc, without stopping the process): "
                         "logs/<NODE>-syscalls.txt")
    ap.add_argument("--gcs", action="store_true", help="a GCS namespace with a UDP sink")
    ap.add_argument("--timeout", type=float, default=None, help="wall limit (default duration + 60)")
    ap.add_argument("--python", default=sys.executable, help="the nodes' interpreter")
    ap.add_argument("--out", type=Path, required=True, help="work directory (run/ and logs/)")
    args = ap.parse_args(argv)
    ok, why = namespaces_available()
    if not ok:
        print(f"netns_fleet: {why}", file=sys.stderr)
        return 2
    sets = list(args.sets) + ([f"run.duration_s={args.duration}"] if args.duration else [])
    run_dir = args.out / "run"
    schedule: list[tuple[float, str, str]] = []
    for spec in args.cut:
        i, t, d = _at(spec, "--cut")
        schedule.append((t, "cut", f"boat{int(i)}"))
        if d is not None:
            schedule.append((t + d, "restore", f"boat{int(i)}"))
    schedule += [(_at(s, "--kill")[1], "kill", _at(s, "--kill")[0]) for s in args.kill]
    schedule += [(_at(s, "--restart")[1], "restart", _at(s, "--restart")[0]) for s in args.restart]
    schedule += [(_at(s, "--dump")[1], "dump", _at(s, "--dump")[0]) for s in args.dump]
    schedule.sort()
    limit = args.timeout or (args.duration or 600.0) + 60.0
    with NetnsFleet(args.boats, args.out, gcs=args.gcs) as fleet:
        fleet.start_fleet(args.scenario.resolve(), run_dir, sets=sets, python=args.python,
                          gcs_port=14550 if args.gcs else None)
        start = time.monotonic()
        fleet.note("fleet started")
        stop_sampling = threading.Event()
        for name in args.sample:
            threading.Thread(target=sample_syscalls, daemon=True,
                             args=(fleet, name, fleet.logdir / f"{name}-syscalls.txt",
                                   stop_sampling)).start()
        for t, action, target in schedule:
            while time.monotonic() - start < t:
                time.sleep(0.05)
            if action == "cut":
                fleet.cut(target)
            elif action == "restore":
                fleet.restore(target)
            elif action == "kill":
                fleet.kill(target)
            elif action == "restart":
                fleet.restart(target)
            elif action == "dump":
                pid = fleet.nodes[target].pid
                dump = subprocess.run([str(Path(args.python).parent / "py-spy"), "dump", "--pid",
                                       str(pid)], capture_output=True, text=True, timeout=30)
                path = fleet.logdir / f"{target}-dump-{t:g}s.txt"
                path.write_text(dump.stdout + dump.stderr)
                fleet.note("dump", node=target, file=str(path))
        codes = fleet.wait([n for n in fleet.nodes if n != "gcs-sink"],
                           timeout_s=max(0.0, limit - (time.monotonic() - start)))
        fleet.note("ended", exits=codes)
        stop_sampling.set()
        fleet.stop_all()
        for name, node in fleet.nodes.items():
            print(f"--- {name}: exits {node.exits + [node.returncode()]}")
            print(node.output().rstrip())
            err = node.errors().strip()
            if err.replace("=== start", "").strip(" \n0123456789.ats"):
                print("  stderr:\n" + err)
        (args.out / "events.json").write_text(json.dumps(fleet.events, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

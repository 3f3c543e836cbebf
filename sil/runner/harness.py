"""Multi-process harness: start a run's router, plants and autopilots, supervise, stop.

Every child runs ``python -m cpf.cli <role> --scenario <resolved> ...`` with its
output in ``logs/<name>.log``: forked from this process with the node code loaded
(sil/runner/spawn.py), or exec'd where forking is not safe. The harness waits for each to report ready, then
polls them: when all exit 0 the run is complete; when one dies the rest are stopped
and ``ChildFailed`` names it, its exit status and the tail of its log. Ctrl-C, a
crash of the harness or any exception stops every child (SIGTERM, then SIGKILL);
children also die with the harness through PR_SET_PDEATHSIG.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sil.runner import spawn

READY_TIMEOUT_S = 60.0
POLL_S = 0.02
LOST_GRACE_S = 10.0  # after the router ends, how long the other processes may take to end
TERM_GRACE_S = 6.0   # > runtime.process.STOP_GRACE_S: a node writes its rows first


class ChildFailed(RuntimeError):
    def __init__(self, name: str, code: int, log_tail: str):
        why = f"killed by signal {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
        super().__init__(f"{name} stopped ({why}); last lines of its log:\n{log_tail}")
        self.name, self.code = name, code


@dataclass
class Child:
    name: str
    argv: list[str]
    log: Path
    proc: subprocess.Popen | spawn.ForkedNode | None = None


def tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def child_argv(role: str, scenario: Path, run_dir: Path, mode: str, vehicle: int | None):
    argv = [sys.executable, "-m", "cpf.cli", role, "--scenario", str(scenario),
            "--mode", mode, "--run-dir", str(run_dir), "--supervised"]
    return argv + (["--vehicle", str(vehicle)] if vehicle is not None else [])


def plan(scenario: Path, run_dir: Path, mode: str, ids) -> list[Child]:
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    children = [Child("router", child_argv("router", scenario, run_dir, mode, None),
                      logs / "router.log")]
    for role in ("plant", "autopilot"):
        children += [Child(f"{role}-{i}", child_argv(role, scenario, run_dir, mode, i),
                           logs / f"{role}-{i}.log") for i in ids]
    return children


class Supervisor:
    def __init__(self, children: list[Child], run_dir: Path, timeout_s: float, progress=None):
        """``progress(state)``: called while the run goes with the router's progress.json
        (tick, messages, lost vehicles) and ``failsafe`` (vehicle -> cause)."""
        self.children, self.run_dir, self.timeout_s = children, run_dir, timeout_s
        self.progress = progress

    def start(self) -> None:
        """Fork each child from this process with the node code loaded (sil/runner/spawn.py,
        ~1 ms a child), or, with other threads running here, start it with exec."""
        fork = spawn.can_fork()
        if fork:
            spawn.preload()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        for c in self.children:
            if fork:
                c.proc = spawn.fork_node(c.argv, c.log)
                continue
            with c.log.open("wb") as log:
                c.proc = subprocess.Popen(c.argv, stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT, env=env)

    def wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        ready = self.run_dir / "ready"
        while True:
            self._check_failures()
            missing = [c.name for c in self.children if not (ready / c.name).exists()
                       and c.proc.poll() is None]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"not ready after {READY_TIMEOUT_S:.0f} s: {', '.join(missing)}")
            time.sleep(POLL_S)

    def wait_done(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        router_done = None
        while any(c.proc.poll() is None for c in self.children):
            self._check_failures()
            if router_done is None and self.children[0].proc.poll() == 0:
                router_done = time.monotonic()
            if router_done is not None and time.monotonic() - router_done > LOST_GRACE_S:
                self._lost_vehicles()
            if time.monotonic() > deadline:
                running = [c.name for c in self.children if c.proc.poll() is None]
                raise RuntimeError(f"run exceeded {self.timeout_s:.0f} s; still running: "
                                   f"{', '.join(running)}")
            if self.progress is not None:
                self._show_progress()
            time.sleep(POLL_S)
        self._check_failures()

    def _show_progress(self) -> None:
        try:
            state = json.loads((self.run_dir / "progress.json").read_text())
        except (OSError, ValueError):   # not written yet, or being replaced
            return
        flags = self.run_dir / "failsafe"
        state["failsafe"] = {p.name: p.read_text() for p in flags.iterdir()} if flags.is_dir() else {}
        self.progress(state)

    def _lost_vehicles(self) -> None:
        """The router ended the run without some vehicles (real time: silent past
        run.vehicle_timeout_s, e.g. a hung autopilot): name them and fail."""
        running = [c.name for c in self.children if c.proc.poll() is None]
        try:
            stats = json.loads((self.run_dir / "raw" / "router.json").read_text())
            lost = sorted({e["vehicle"] for e in stats.get("lost_vehicles", []) if e["event"] == "lost"})
        except (OSError, ValueError):
            lost = []
        who = f"vehicle(s) {lost} lost (silent past run.vehicle_timeout_s)" if lost else \
            "the router ended the run"
        raise RuntimeError(f"{who}; stopped what was still running: {', '.join(running)}")

    def _check_failures(self) -> None:
        for c in self.children:
            code = c.proc.poll() if c.proc else None
            if code not in (None, 0):
                raise ChildFailed(c.name, code, tail(c.log))

    def stop_all(self) -> None:
        alive = [c for c in self.children if c.proc and c.proc.poll() is None]
        for c in alive:
            c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + TERM_GRACE_S
        for c in alive:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def make_throwaway_keys(run_dir: Path) -> None:
    """MAVLink signing keys for one SIL run (``mavlink.signing.generate``), 0600 files
    in ``<run_dir>/keys/``; the run directory is the only place they exist."""
    from comms.link_signing import GENERATED
    from comms.mavlink_signing import generate_key_file
    (run_dir / "keys").mkdir(mode=0o700, exist_ok=True)
    for name in GENERATED.values():
        generate_key_file(run_dir / "keys" / name)


def run_children(scenario: Path, run_dir: Path, mode: str, ids, timeout_s: float,
                 throwaway_keys: bool = False, progress=None) -> float:
    """Run every process of the scenario to completion; return the wall times [s]:
    ``start_up_s`` until every process reported ready, ``wall_s`` in all."""
    if throwaway_keys:
        make_throwaway_keys(run_dir)
    sup = Supervisor(plan(scenario, run_dir, mode, ids), run_dir, timeout_s, progress)
    t0 = time.perf_counter()
    try:
        sup.start()
        sup.wait_ready()
        ready = time.perf_counter() - t0
        sup.wait_done()
    finally:
        sup.stop_all()
    return {"start_up_s": ready, "wall_s": time.perf_counter() - t0}

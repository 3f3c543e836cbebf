"""One life cycle for every node process: the autopilot, the plant and the router.

In the manner of MOOS-IvP's AppCastingMOOSApp or PX4's ModuleBase, a node provides
hooks and this base owns the rest:

1. set-up: the node's constructor (sockets, sessions, files: a port in use or a bad
   key fails here, before anything is marked ready);
2. ``connect()``: what must be reachable before the harness may count on the node
   (the autopilot's router), then ``<run_dir>/ready/<name>`` (``mark_ready``);
3. ``start()``: bring-up (the autopilot arms its vehicle and asks for GUIDED);
4. the loop, in one of two drivers (below), each tick ``step(k)``;
5. ``finish()``: the end-of-run handshakes after the last tick (``finish_lockstep``,
   ``finish_realtime`` where they differ);
6. ``report()``: the node's statistics, with the loop's and how it ended, written where
   the harness merges them; on every ending (a stop request, a stalled peer, an error),
   so a node always leaves what it recorded and says why it ends there;
7. ``close()``: sockets and sessions, always.

A stop request (SIGTERM, SIGINT: ``Stopped``, runtime/process.py) may come at any
instant after set-up: the report is written and ``Stopped`` goes on to the node's
command (sil/runner/nodes.py), which exits 143.

**Lockstep driver**: ``begin_lockstep()``, then ticks k = 0, 1, ... while ``running(k)``: ``inputs(k)`` takes what
has arrived (it may block briefly, and re-send what a peer may have lost) until
``due(k)`` says tick k's inputs are in hand; then ``step(k)``. Sim time advances as
fast as the peers answer; the numbers do not depend on how fast that is.

**Real-time driver**: ``begin_realtime()``, then ``next_tick()`` blocks until the next tick is due by the wall
clock or by a peer (the autopilot ticks on the plant's measurements) and returns its
index, or None when the run is over; then ``step(k)``. The base measures each interval
between tick starts against ``period_s``: jitter (p99 of |interval - period|, the
start-up interval left out) and deadline misses (an interval over two periods).

**Watchdog**: ``wait(what, done, poll)`` calls ``poll()`` until ``done()``; ``poll()``
returning False (no sign of the peer) for ``stall_s`` of wall time in a row ends the
node with ``Stalled`` naming what it waited for. Every wait of every node goes
through it, so no node can hang on a dead peer.

The hooks hold no mode flag: lockstep uses ``inputs``/``due``/``running``, real time
``next_tick``; ``step`` is the same in both (``realtime_step`` where a node's real-time
tick is another unit: the plant's is one plant step).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from runtime.node_io import Stalled, cpu_times
from runtime.process import Stopped, mark_ready, raise_priority, settle_heap

STALL_S = 30.0    # no sign of a peer for this long (wall clock): the node gives up
MODES = ("lockstep", "realtime")


class Node:
    """Subclasses set ``name`` (for messages, e.g. "autopilot 2"), ``ready_name`` (the
    harness's ``ready/`` file, e.g. "autopilot-2"), ``run_dir``, ``period_s`` (the
    real-time tick) and ``realtime_priority``, and implement the hooks."""

    name = "node"
    ready_name = "node"
    stall_s = STALL_S
    period_s = 0.1
    realtime_priority = 0
    run_dir: Path | None = None

    # ---- hooks ------------------------------------------------------------------------

    def connect(self) -> None:
        """Before the node is marked ready: peers it cannot run without."""

    def start(self) -> None:
        """After the node is marked ready, before the first tick (bring-up)."""

    def begin_lockstep(self) -> None:
        """Lockstep, before tick 0: what opens the run (a fence, measurement 0)."""

    def begin_realtime(self) -> None:
        """Real time, before the first tick: what opens the run (the clock's start)."""

    def running(self, k: int) -> bool:
        """Lockstep: tick ``k`` is part of the run."""
        raise NotImplementedError

    def inputs(self, k: int) -> bool:
        """Lockstep: take what arrived toward tick ``k`` (may block briefly, may re-send
        what a peer lost); True if a peer was heard."""
        raise NotImplementedError

    def due(self, k: int) -> bool:
        """Lockstep: tick ``k``'s inputs are in hand (or the run ended before it)."""
        raise NotImplementedError

    def awaiting(self, k: int) -> str:
        """Lockstep: what tick ``k`` still waits for, for the watchdog's message."""
        return f"input for tick {k}"

    def next_tick(self) -> int | None:
        """Real time: block until the next tick is due; its index, or None: the end."""
        raise NotImplementedError

    def step(self, k: int) -> None:
        """Tick ``k``: the node's work, the same in both drivers."""
        raise NotImplementedError

    def realtime_step(self, k: int) -> None:
        """Real time: tick ``k`` (the plant's real-time tick is one plant step)."""
        self.step(k)

    def finish(self) -> None:
        """After the last tick: end-of-run handshakes."""

    def finish_lockstep(self) -> None:
        """After the lockstep driver's last tick (default ``finish``)."""
        self.finish()

    def finish_realtime(self) -> None:
        """After the real-time driver's last tick (default ``finish``)."""
        self.finish()

    def report(self, loop: dict | None, ended: str) -> None:
        """Write the node's statistics with ``loop`` (None: it did not end) and how it
        ended (``ended``: "completed", "stopped: SIGTERM", "failed: <why>") where the
        harness merges them."""

    def close(self) -> None:
        """Sockets, sessions, files."""

    # ---- owned by the base ------------------------------------------------------------

    def wait(self, what, done, poll, *args, stall_s: float | None = None) -> None:
        """Poll until ``done(*args)``; ``poll(*args)`` False for ``stall_s`` (default the
        node's) in a row: ``Stalled``. ``what``: a text, or a callable of ``args`` giving
        it (made only for the message). The lockstep driver waits every tick with the tick
        as ``args`` (``wait(self.awaiting, self.due, self.inputs, k)``): no closure a tick."""
        if done(*args):
            return
        limit = self.stall_s if stall_s is None else stall_s
        last = time.monotonic()
        while True:
            if poll(*args):
                last = time.monotonic()
            elif time.monotonic() - last > limit:
                text = what(*args) if callable(what) else what
                raise Stalled(f"{self.name}: no {text} in {limit:.0f} s")
            if done(*args):
                return

    def run_lockstep(self) -> dict:
        """The lockstep driver; the loop's statistics (wall from tick 0's start, the
        wait before it as ``start_barrier_s``, CPU of the loop, ticks)."""
        cpu0 = cpu_times()
        t0 = t_start = time.perf_counter()
        self.begin_lockstep()
        running, due, inputs, step = self.running, self.due, self.inputs, self.step
        k = 0
        while running(k):
            self.wait(self.awaiting, due, inputs, k)
            if not running(k):   # the end came while tick k waited
                break
            if k == 0:
                t_start = time.perf_counter()
            step(k)
            k += 1
        wall = time.perf_counter() - t_start
        self.finish_lockstep()
        return {"wall_s": wall, "start_barrier_s": round(t_start - t0, 4), "ticks": k,
                "loop_cpu_s": _cpu_since(cpu0)}

    def run_realtime(self) -> dict:
        """The real-time driver; the loop's statistics (wall from the first tick, jitter,
        deadline misses, ticks, CPU, the scheduling it got)."""
        scheduling = raise_priority(self.realtime_priority, self.name)
        cpu0 = cpu_times()
        period = self.period_s
        intervals: list[float] = []
        t_first = t_last = None
        ticks = 0
        self.begin_realtime()
        while (k := self.next_tick()) is not None:
            now = time.monotonic()
            # the first interval is start-up (tick 0's inputs repeat until the peer's
            # clock starts), not jitter
            if t_last is not None and ticks >= 2:
                intervals.append(now - t_last)
            t_first = now if t_first is None else t_first
            t_last = now
            ticks += 1
            self.realtime_step(k)
        wall = 0.0 if t_first is None else time.monotonic() - t_first
        self.finish_realtime()
        jitter = sorted(abs(x - period) for x in intervals) or [0.0]
        return {"wall_s": wall, "ticks": ticks,
                "loop_jitter_p99_ms": 1e3 * jitter[min(len(jitter) - 1, int(0.99 * len(jitter)))],
                "loop_jitter_max_ms": 1e3 * jitter[-1],
                "deadline_misses": sum(1 for x in intervals if x > 2 * period),
                "loop_cpu_s": _cpu_since(cpu0), "scheduling": scheduling}

    def run(self, mode: str) -> int:
        """The whole life cycle (module docstring); 0 when the loop and its end went well."""
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}: expected one of {MODES}")
        try:
            self.connect()
            settle_heap()
            mark_ready(self.run_dir, self.ready_name)
            self.start()
            loop = self.run_lockstep() if mode == "lockstep" else self.run_realtime()
            self.report(loop, "completed")
        except Stopped as exc:   # what was recorded stays, and says why it ends there
            self._report_anyway(f"stopped: {exc}")
            raise
        except BaseException as exc:   # Stalled, a socket error, a bug
            self._report_anyway(f"failed: {exc}" if str(exc) else f"failed: {type(exc).__name__}")
            raise
        finally:
            self.close()
        return 0

    def _report_anyway(self, ended: str) -> None:
        """The report on an abnormal ending; its own failure must not hide the cause."""
        try:
            self.report(None, ended)
        except Exception as exc:   # noqa: BLE001 - the original error goes on
            print(f"{self.name}: could not write its report ({exc})", file=sys.stderr, flush=True)


def _cpu_since(cpu0: dict) -> float:
    cpu1 = cpu_times()
    return cpu1["user_s"] + cpu1["sys_s"] - cpu0["user_s"] - cpu0["sys_s"]

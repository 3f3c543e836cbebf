"""Pacing for real-time loops. The laws never read a clock (their time is the
measurement's stamp, or a step counter); the node processes read the wall clock for
pacing, waits and timeouts (runtime/node.py). ``FixedRateLoop`` takes its time source as
arguments (``now``, ``sleep``), so tests can drive it.

``FixedRateLoop`` paces a real-time loop: ``wait()`` sleeps until the next tick's
deadline and records how late each tick started (jitter); a tick whose work ends
after the next deadline is a deadline miss.
"""
from __future__ import annotations

import time


class FixedRateLoop:
    def __init__(self, period_s: float, now=time.monotonic, sleep=time.sleep):
        self.period = period_s
        self.now, self.sleep = now, sleep
        self.t0 = None
        self.tick = 0
        self.lateness_s: list[float] = []
        self.deadline_misses = 0

    def start(self, ago_s: float = 0.0, tick: int = 0) -> None:
        """Tick ``tick`` starts now, or ``ago_s`` ago (a loop that joins a clock already
        running: tick 0 was at now - ago_s - tick * period)."""
        self.t0 = self.now() - ago_s - tick * self.period
        self.tick = tick

    def deadline(self, tick: int) -> float:
        return self.t0 + tick * self.period

    def wait(self) -> int:
        """Close the current tick, sleep until the next one starts; return its index."""
        done = self.now()
        self.tick += 1
        target = self.deadline(self.tick)
        if done > target:
            self.deadline_misses += 1
        elif target - done > 0:
            self.sleep(target - done)
        self.lateness_s.append(max(0.0, self.now() - target))
        return self.tick

    def stats(self) -> dict:
        late = sorted(self.lateness_s)
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))] if late else 0.0
        return {"ticks": self.tick, "deadline_misses": self.deadline_misses,
                "loop_jitter_p99_ms": 1e3 * p99,
                "loop_jitter_max_ms": 1e3 * (late[-1] if late else 0.0)}

"""The mission time of a real-time run: one tick 0 for every node, on every host.

In lockstep every node counts the same ticks by construction. In real time each node
has its own wall clock, so the fleet needs one instant for tick 0, the **mission
epoch** (UNIX time [s]). The router decides it (``MissionStart``): once every vehicle
has said HELLO after its bring-up (armed, GUIDED), or ``run.fleet_start_timeout_s``
after the first HELLO, the epoch is ``START_MARGIN_S`` ahead, so that every vehicle has
the CLOCK message that announces it (comms/messages.py) before it comes. Each vehicle
(``MissionClock``) starts its first tick at the epoch; one that comes later (a late
bring-up, a restart) starts at the tick the mission is at. Tick k of every node is then
the same instant, epoch + k dt, to within the hosts' clock agreement: the hosts'
clocks must be disciplined (NTP, PTP, GNSS time; docs/deployment.md "Mission time"
says how to check).

Each CLOCK also carries the router's wall clock at sending, so a vehicle measures, as it
joins, ``offset = its wall clock at receipt - the router's at sending``: the hosts'
clock difference plus the one-way latency, logged and kept in the statistics.

Wall time is passed in (``wall``), never read here.
"""
from __future__ import annotations

import math

START_MARGIN_S = 1.0    # the epoch is this far ahead of the router's decision
CLOCK_EVERY_S = 1.0     # the router repeats the CLOCK to every vehicle this often
HELLO_EVERY_S = 0.5     # a vehicle repeats its HELLO this often until a CLOCK comes
MAX_OFFSETS = 1000      # offsets kept: memory stays bounded
ADOPT_SLACK_S = 5.0     # a restarted router takes up an epoch whose READY tick is this near now


class MissionStart:
    """The router's side: who has said HELLO, and the epoch once decided."""

    def __init__(self, vehicle_ids, timeout_s: float, margin_s: float = START_MARGIN_S):
        self.ids = frozenset(vehicle_ids)
        self.timeout_s, self.margin_s = timeout_s, margin_s
        self.up: dict[int, float] = {}       # vehicle -> wall time of its first HELLO
        self.epoch: float | None = None
        self.adopted = False                 # the epoch came from the vehicles (a restart)

    def hello(self, vehicle_id: int, wall: float) -> None:
        self.up.setdefault(vehicle_id, wall)

    def decide(self, wall: float) -> float | None:
        """The epoch, decided now if every vehicle is up or the first came
        ``timeout_s`` ago; None while the router waits."""
        if self.epoch is None and self.up and (
                self.ids <= self.up.keys() or wall - min(self.up.values()) >= self.timeout_s):
            self.epoch = wall + self.margin_s
        return self.epoch

    def adopt(self, epochs: dict[int, tuple[float, int]], wall: float, dt_s: float) -> float | None:
        """A router started again while the mission goes on: the epoch the vehicles keep
        time by (each READY carries it with its tick), taken once one is consistent
        with its own tick (that tick is now, give or take ADOPT_SLACK_S); a forged or
        stale one is not. None if none is (yet)."""
        if self.epoch is None:
            for epoch, tick in epochs.values():
                if abs(tick * dt_s - (wall - epoch)) <= ADOPT_SLACK_S:
                    self.epoch = epoch
                    self.adopted = True
                    break
        return self.epoch

    def missing(self) -> list[int]:
        return sorted(self.ids - self.up.keys())


class MissionClock:
    """A vehicle's side: the epoch from the router's CLOCK, the ticks it implies, and the
    clock offsets measured from each CLOCK."""

    def __init__(self, dt_us: int):
        self.dt_s = dt_us * 1e-6
        self.epoch: float | None = None
        self.last_seq = 0            # the router's count of this vehicle's messages
        self.offsets: list[float] = []
        # offsets are measured only while the vehicle waits on its bus (its join): a CLOCK
        # is then taken as it arrives; later ones wait in the queue up to a tick
        self.measuring = False
        self.heard: float | None = None   # wall time of the last CLOCK: the router is there
        self.silent = False
        self.silences: list[tuple[float, float | None]] = []   # (from, to) wall times

    def router_news(self, wall: float, timeout_s: float) -> str | None:
        """What changed about the router: "silent" once no CLOCK has come for
        ``timeout_s`` (they come every CLOCK_EVERY_S), "back" when one comes again;
        else None. Recorded in ``silences``."""
        if self.heard is None:
            return None
        quiet = wall - self.heard > timeout_s
        if quiet == self.silent:
            return None
        self.silent = quiet
        if quiet:
            if len(self.silences) < MAX_OFFSETS:
                self.silences.append((self.heard, None))
            return "silent"
        if self.silences and self.silences[-1][1] is None:
            self.silences[-1] = (self.silences[-1][0], self.heard)
        return "back"

    def on_clock(self, epoch: float, router_wall: float, last_seq: int, wall: float) -> None:
        """A CLOCK sent at the router's ``router_wall`` and received at this host's
        ``wall`` [UNIX s]: ``epoch`` 0 means the router is still waiting for the fleet.
        The epoch is taken once (a later, different one is ignored: a mission has one)."""
        self.heard = wall
        if self.measuring and len(self.offsets) < MAX_OFFSETS:
            self.offsets.append(wall - router_wall)
        if epoch > 0.0 and self.epoch is None:
            self.epoch = epoch
            self.last_seq = last_seq

    def tick_at(self, wall: float) -> int:
        """The mission tick at wall time ``wall`` (0 before the epoch)."""
        return max(0, math.floor((wall - self.epoch) / self.dt_s))

    def stats(self) -> dict:
        """The epoch and the offsets measured (the smallest bounds the clock error)."""
        offs = self.offsets
        return {"epoch_unix_s": self.epoch, "clocks": len(offs),
                "router_silences_s": [[round(a - (self.epoch or 0.0), 3),
                                       None if b is None else round(b - (self.epoch or 0.0), 3)]
                                      for a, b in self.silences],
                "offset_min_ms": round(1e3 * min(offs), 3) if offs else None,
                "offset_max_ms": round(1e3 * max(offs), 3) if offs else None}

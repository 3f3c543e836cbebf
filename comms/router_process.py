"""``cpf router``: the fleet's gamma-message router as a process (Zenoh router mode).

Every gamma message goes through here; the channel model decides who gets it and
when. The ledger (``router.jsonl``) and counters go to the run directory at the end.
The router also decides when a run until the path end ends (docs/design.md section 5):
in lockstep by END marks (comms/router.py), in real time by a STOP message to every
vehicle once every vehicle not lost has reported its target at the path's end.

The life cycle is the one every node shares (runtime/node.py). The router's lockstep
tick k is the fleet's barrier: done when every vehicle has said READY(k+1); its work
happens as payloads (on Zenoh's thread) and marks (on this one) arrive. Its real-time
tick is one turn of the delivery loop: take what came, deliver what is due, through a
sender thread per vehicle (comms/router_senders.py), so that a put to a dead link never
holds up the loop.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import Counter
from pathlib import Path

from comms.build import channel_from_scenario, uses_distance
from comms.channel import LedgerFile
from comms.lockstep_clock import READY, decode_mark, encode_mark
from comms.mavlink_udp import UdpEndpoint, resolved
from comms.messages import ROUTER_ID, STOP, DecodeError, GammaMessage, encode
from comms.router_fleet import FleetWatch
from comms.router import RouterCore
from comms.router_senders import Senders
from comms.zenoh_bus import RouterLink, Truth
from runtime.config import LoadedScenario
from comms.zenoh_auth import credentials_dir, router_auth
from runtime.endpoints import autopilot_clock_address, router_clock_address, router_endpoint
from runtime.node import Node
from runtime.node_io import cpu_times
from runtime.run_end import RunEnd

LEDGER_TICKS = 1000          # router.jsonl grows by batches of about this many ticks ...
LEDGER_FLUSH_S = 2.0         # ... or of what settled in this much wall time, if fewer
REALTIME_LEDGER_LAG_S = 10.0  # real time: a copy may reach the router this late
PROGRESS_S = 0.5   # progress.json at most this often (wall clock)
# lockstep, a run until the path end: after the last READY, answer repeated READYs (a
# lost END) until the clock socket has been quiet this long (vehicles re-send at 0.2 s)
END_LINGER_S = 0.5


class RouterProcess(Node):
    def __init__(self, loaded: LoadedScenario, run_dir, mode: str = "lockstep"):
        scn = loaded.scenario
        self.run_dir = run_dir
        self.name = self.ready_name = "router"
        self.ids = sorted(v.id for v in scn.vehicles)
        self.dt_us = round(1e6 / scn.run.control_rate_hz)
        self.n_ticks = scn.run_ticks()   # the fixed duration's, or the cap's
        self.until_path_end = scn.until_path_end
        distance = uses_distance(scn)   # the plants then send their true positions here
        channel = channel_from_scenario(scn)
        # real time has no lookahead: the run ends when the last target arrives
        lookahead = channel.min_delay_us() // self.dt_us if mode == "lockstep" else 0
        self.end = RunEnd(self.ids, self.n_ticks, lookahead, self.until_path_end)
        self.core = RouterCore(channel, self.ids, self.dt_us, positions_needed=distance,
                               end=self.end)
        self.end_summary: dict | None = None
        # the clock socket first: a port in use fails before Zenoh opens
        self.clock = UdpEndpoint(*router_clock_address(scn)) if mode == "lockstep" else None
        directory = credentials_dir(loaded, run_dir)   # comms/zenoh_auth.py (None: off)
        auth = None if directory is None else router_auth(directory, scn.endpoints.fleet, self.ids)
        self.link = RouterLink(scn.endpoints.fleet, [router_endpoint(scn)], self.ids,
                               truth=distance, auth=auth)
        self.out = self.link   # where copies go: real time puts a sender per vehicle between
        self.lateness_s: list[float] = []
        self.clock_peers = {i: autopilot_clock_address(scn, i) for i in self.ids}
        # a vehicle's READY counts only from its autopilot's clock socket (UDP has no
        # other identity; gamma messages have Zenoh's authentication)
        self.clock_sources = {resolved(a): i for i, a in self.clock_peers.items()}
        self.clock_rejected: Counter[str] = Counter()
        self.vehicle_timeout_s = scn.run.vehicle_timeout_s
        # real time: the mission time, silent, rejoined and restarted vehicles
        self.fleet = FleetWatch(self.ids, scn.neighbours_of(), self.vehicle_timeout_s,
                                scn.run.fleet_start_timeout_s, self.dt_us, self.core, self.link)
        self.lost = self.fleet.lost               # vehicle -> when it was declared lost
        self.to_lost = 0   # real time: copies delivered while their addressee was lost
        self.ledger = LedgerFile(Path(run_dir) / "router.jsonl")   # streamed (take_settled)
        self.flushed_tick = 0
        self.ledger_flushed = time.monotonic()
        self.lock = threading.Lock()   # the core and the ledger: main thread and Zenoh's
        self.last_progress = 0.0
        self.done = threading.Event()   # lockstep: the core says the run has ended
        self.progress = 0               # lockstep: releases so far (the watchdog's sign of life)
        self.loop_cpu_s: float | None = None
        self.turn = -1                  # real time: delivery-loop turns
        if distance:  # real time: ranges from the newest truth of each vehicle
            self.realtime_positions = lambda t_s: self.core.latest_positions()

    # ---- lockstep hooks (runtime/node.py) ---------------------------------------------

    def begin_lockstep(self) -> None:
        """Gamma payloads are handled on Zenoh's thread as they arrive; one lock keeps
        the core single-threaded with the marks handled on this thread."""
        def on_item(item) -> None:   # Zenoh's thread
            with self.lock:
                if isinstance(item, Truth):
                    self.send(self.core.on_truth(item.vehicle_id, item.payload))
                else:
                    self.send(self.core.on_payload(*item))
        self.link.handle_in_callbacks(on_item)

    def send(self, release) -> None:
        """What a payload or mark released: copies on Zenoh, RELEASE / END marks on UDP."""
        for dst, out in release.data:
            self.link.deliver(dst, out)
        for dst, mark in release.marks:
            self.clock.send_to(encode_mark(mark), self.clock_peers[dst])
        self.progress += 1
        self.stream_ledger(0)
        if self.core.ended():
            self.done.set()

    def running(self, k: int) -> bool:
        return not self.done.is_set()

    def due(self, k: int) -> bool:
        """Tick k is complete: every vehicle has said READY(k+1) (or the run ended)."""
        with self.lock:
            ready = self.core.ready
            return self.done.is_set() or (len(ready) == len(self.ids) and min(ready.values()) > k)

    def awaiting(self, k: int) -> str:
        with self.lock:
            missing = [i for i in self.ids if self.core.ready.get(i, -1) <= k]
        return f"READY({k + 1}) from vehicles {missing}"

    def inputs(self, k: int) -> bool:
        """The vehicles' READY marks (0.5 s at most); True if anything was released
        since the last call (a payload on Zenoh's thread counts)."""
        before = self.progress
        if time.monotonic() - self.last_progress >= PROGRESS_S:   # the lock only when due
            with self.lock:
                self.report_progress()
        self.take_marks(0.5)
        if self.link.handler_error is not None:
            raise self.link.handler_error
        return self.progress != before

    def take_marks(self, timeout_s: float) -> bool:
        """READY marks from the clock socket, each checked (form, kind, sender's address)
        before the core sees it; True if one was taken."""
        took = False
        for datagram, address in self.clock.recv_from(timeout_s):
            try:
                mark = decode_mark(datagram)
            except DecodeError as exc:
                self.clock_rejected[exc.reason] += 1
                continue
            if mark.kind != READY or mark.vehicle_id not in self.clock_peers:
                self.clock_rejected["not_a_vehicle_ready"] += 1
                continue
            if self.clock_sources.get(address) != mark.vehicle_id:
                self.clock_rejected["wrong_address"] += 1
                continue
            with self.lock:
                self.send(self.core.on_ready(mark.vehicle_id, mark.tick, mark.count, mark.arrived))
            took = True
        return took

    def step(self, k: int) -> None:
        """Nothing more: tick k's releases went out as its marks and payloads came."""

    def finish_lockstep(self) -> None:
        """A run until the path end: answer repeated READYs (a vehicle that lost END
        re-sends at 0.2 s) until the clock socket has been quiet END_LINGER_S."""
        if self.until_path_end:
            quiet_since = time.monotonic()
            while time.monotonic() - quiet_since <= END_LINGER_S:
                if self.take_marks(0.1):
                    quiet_since = time.monotonic()
        with self.lock:
            self.end_summary = self.end.summary(self.dt_us)

    # ---- real-time hooks ---------------------------------------------------------------

    def begin_realtime(self) -> None:
        """Mission time 0 is not known yet (comms/router_fleet.py decides it); until then
        the router's clock counts from its start."""
        self.fleet.t0 = time.monotonic()
        # every copy out through a sender thread per vehicle (comms/router_senders.py)
        self.out = self.fleet.link = Senders(self.link.deliver, self.ids)
        if self.core.positions_needed:
            self.core.channel.positions = self.realtime_positions

    def next_tick(self) -> int | None:
        """One turn of the delivery loop: wait for what comes until the next copy is due
        (at most 0.2 s) and take it; None once every vehicle not lost has run its last
        tick, or (a run until the path end) every target has arrived: then STOP."""
        fleet = self.fleet
        if not fleet.all_lost() and self.core.all_ready(self.n_ticks, excluding=self.lost):
            return None
        if fleet.all_lost() and \
                fleet.mission_s() > self.n_ticks * self.dt_us * 1e-6 + self.vehicle_timeout_s:
            return None   # every vehicle lost, and the run's planned end long past
        if self.until_path_end and self.all_arrived():
            self.stop_vehicles(fleet.mission_s())
            return None
        channel = self.core.channel
        now_us = round(fleet.mission_s() * 1e6)
        due = channel.next_due_us()
        wait_s = 0.2 if due is None else min(0.2, max(0.0, (due - now_us) * 1e-6))
        for item in self.link.receive(wait_s):
            if isinstance(item, Truth):
                self.core.on_truth(item.vehicle_id, item.payload, realtime=True)
            else:
                fleet.heard[item[0]] = time.monotonic()
                self.core.on_payload(*item, round(fleet.mission_s() * 1e6))
        fleet.answer_hellos()
        self.turn += 1
        return self.turn

    def realtime_step(self, turn: int) -> None:
        """Silent vehicles, progress, the ledger, then every copy due by now."""
        channel = self.core.channel
        self.fleet.watch_silence()
        self.report_progress()
        self.stream_ledger(round(REALTIME_LEDGER_LAG_S * 1e6 / self.dt_us))
        now_us = round(self.fleet.mission_s() * 1e6)
        while (due := channel.next_due_us()) is not None and due <= now_us:
            self.lateness_s.append((now_us - due) * 1e-6)
            for dst, out in channel.release(due, now_us * 1e-6):
                if dst in self.lost:   # handed to Zenoh all the same: it may come back
                    self.to_lost += 1
                self.out.deliver(dst, out)

    def finish_realtime(self) -> None:
        """The end's summary: the tick every vehicle not lost reached; with every vehicle
        lost, the furthest any reached, and the reason ``all_lost``."""
        if self.end_summary is None:
            live = [self.core.ready.get(i, 0) for i in self.ids if i not in self.lost]
            last = (min(live) if live else max(self.core.ready.values(), default=0)) - 1
            self.end_summary = self.end.summary(self.dt_us, last)
            if not live:
                self.end_summary["reason"] = "all_lost"
                print(f"router: every vehicle lost; the run ends at tick {last}", flush=True)

    def all_arrived(self) -> bool:
        """Real time: every vehicle not lost has reported its target at the path's end."""
        return all(i in self.end.arrivals for i in self.ids if i not in self.lost)

    def stop_vehicles(self, t_s: float) -> None:
        """Real time: a STOP (router only) on every vehicle's rx key; the run ends with
        the tick every vehicle not lost has finished (its READY says how far it is)."""
        for i in self.ids:
            self.out.deliver(i, encode(GammaMessage(ROUTER_ID, 1, t_s, 0.0, STOP, dst=i)))
        last = min((self.core.ready.get(i, 0) for i in self.ids if i not in self.lost),
                   default=0) - 1
        self.end_summary = self.end.summary(self.dt_us, last)
        print(f"router: every target has reached the end of the path; stopping the vehicles "
              f"after tick {last}", flush=True)

    def stream_ledger(self, lag_ticks: int) -> None:
        """Every LEDGER_TICKS ticks or LEDGER_FLUSH_S of wall time, append to router.jsonl
        the records sent before the tick every vehicle has reached (minus ``lag_ticks``:
        real time, where a copy can reach the router after a later tick's READY); nothing
        sent earlier can still come. So a router that is killed loses only the last few
        seconds of its ledger."""
        reached = min((self.core.ready.get(i, -1) for i in self.ids if i not in self.lost),
                      default=-1) - lag_ticks
        if reached <= self.flushed_tick:
            return
        if reached - self.flushed_tick >= LEDGER_TICKS or \
                time.monotonic() - self.ledger_flushed >= LEDGER_FLUSH_S:
            self.ledger.write(self.core.channel.take_settled(reached * self.dt_us * 1e-6))
            self.flushed_tick = reached
            self.ledger_flushed = time.monotonic()

    def report_progress(self) -> None:
        """``<run_dir>/progress.json`` about twice a wall second, for the harness's progress
        display: the tick every vehicle has reached, messages so far, lost vehicles."""
        now = time.monotonic()
        if now - self.last_progress < PROGRESS_S:
            return
        self.last_progress = now
        ready = self.core.ready
        counts = self.core.channel.counts()
        state = {"tick": min(ready.values()) if len(ready) == len(self.ids) else 0,
                 "submitted": counts["messages_submitted"], "delivered": counts["messages_delivered"],
                 "lost": sorted(self.lost)}
        tmp = Path(self.run_dir) / "progress.json.tmp"
        tmp.write_text(json.dumps(state))
        os.replace(tmp, Path(self.run_dir) / "progress.json")

    def close_senders(self) -> None:
        """Real time: the senders send what is queued (the STOPs among it) for a bounded
        time, then stop (idempotent)."""
        if isinstance(self.out, Senders):
            self.out.close()

    def close(self) -> None:
        self.close_senders()   # before the link: a sender's put after it would fail
        self.link.close()
        if self.clock is not None:
            self.clock.close()

    def acoustic_end_s(self) -> float:
        """The end [s] of the run the acoustic summary covers: the end's time (as the
        in-process run's), else the last tick released (lockstep) or the mission time."""
        if self.end_summary is not None and self.end_summary.get("t_s") is not None:
            return self.end_summary["t_s"]
        if self.clock is not None:
            return max(0, self.core.released_tick) * self.dt_us * 1e-6
        return max(0.0, self.fleet.mission_s())

    def report(self, loop: dict | None, ended: str) -> None:
        """The ledger's rest to router.jsonl, the counters to raw/router.json."""
        run_dir = Path(self.run_dir)
        self.close_senders()   # their counts are final only then
        with self.lock:   # lockstep: Zenoh's thread may still be handing in payloads
            self.ledger.write(self.core.channel.take_settled(math.inf))
            self.ledger.close()
        late = sorted(self.lateness_s)
        stats = dict(self.core.channel.counts(), ended=ended, rejected=dict(self.core.rejected),
                     link_dropped=dict(self.link.dropped), cpu=cpu_times(),
                     send_failures=self.link.send_failures,
                     # the ledger's "delivered" = handed to Zenoh; these went to a vehicle
                     # the router had declared lost (most are never received)
                     delivered_while_lost=self.to_lost,
                     **(self.out.stats() if isinstance(self.out, Senders) else {}),
                     clock_rejected=dict(self.clock_rejected), **self.fleet.stats(),
                     clock=self.clock.stats() if self.clock is not None else {},
                     loop_cpu_s=(loop or {}).get("loop_cpu_s"), end=self.end_summary,
                     delivery_lateness_p99_ms=1e3 * late[int(0.99 * (len(late) - 1))] if late else 0.0)
        channel = self.core.channel
        if hasattr(channel, "acoustic_summary"):   # [channel] medium = "acoustic"
            stats["acoustic"] = channel.acoustic_summary(self.acoustic_end_s())
        raw = run_dir / "raw"
        raw.mkdir(parents=True, exist_ok=True)
        (raw / "router.json").write_text(json.dumps(stats, indent=1, sort_keys=True))

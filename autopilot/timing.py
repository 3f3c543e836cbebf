"""How an autopilot process keeps time with the fleet, one class per mode, chosen once at
set-up so that the process's hooks hold no mode flag (runtime/node.py).

Lockstep (``LockstepTime``, docs/design.md section 5): the router's marks on the clock
socket (comms/lockstep_clock.py) say which tick may run and how many rx payloads are due
by it; this vehicle answers READY(k+1, sent, arrived) at the end of tick k. Clocks are
shared (every vehicle is within a tick of this one), so a gamma message stamped more than
the inbox filter's margin ahead of this vehicle's time is refused. The run ends at an END
mark (a run until the path end) or after the fixed duration's last tick.

Real time (``RealtimeTime``): each measurement of the plant's fixed-rate loop drives a
tick; progress goes to the router as READY messages on Zenoh. Tick 0 is the mission
epoch the router announces (CLOCK messages, comms/mission_time.py), the same instant on
every host, so a measurement may carry at most the mission's tick now (and the slack of
autopilot/plausibility.py), and a gamma message at most a stamp of the mission time now
plus the inbox filter's margin (2 s: far more than the hosts' clocks disagree by under
NTP). The router ends a run until the path end with a STOP message.
"""
from __future__ import annotations

import time
from collections import Counter

from comms import lockstep_clock
from comms.mavlink_udp import UdpEndpoint, resolved
from autopilot.plausibility import AHEAD_TICKS
from comms.messages import (ACK, CLOCK, JOINED, LOST, READY, STATE, STOP, DecodeError,
                            GammaMessage, encode)
from comms.mission_time import MissionClock

RESEND_READY_S = 0.2   # lockstep: re-send READY after this much silence from the router


class LockstepTime:
    kinds = (STATE, ACK, LOST)   # a STOP is a real-time ending: refused here

    def __init__(self, vehicle_id: int, dt_us: int, own_address, router_address):
        self.vid, self.dt_us = vehicle_id, dt_us
        self.clock = UdpEndpoint(*own_address, *router_address)
        self.router_clock = resolved(router_address)
        self.release_counts: dict[int, int] = {}   # tick -> rx payloads due by then (RELEASE)
        self.end_tick: int | None = None            # END(k) came: tick k is not run
        self.rejected: Counter[str] = Counter()
        self.fences = 0                             # fences put on Zenoh (not gamma messages)

    def now_s(self, tick: int | None) -> float | None:
        """This vehicle's sim time for the inbox filter's future-stamp check."""
        return ((tick + 1) if tick is not None else 0) * self.dt_us * 1e-6

    def max_tick(self, intake) -> int:
        """The largest tick a measurement may carry now: the next one and the slack."""
        return intake.max_tick(0)

    def last_seq(self) -> int:
        return 0

    def router_news(self) -> None:
        return None   # lockstep: a silent router stalls the tick (the watchdog says so)

    def ready(self, bus, k: int, arrived: int) -> None:
        """READY(k, gamma payloads put on tx so far, 1 + arrival tick or 0)."""
        mark = lockstep_clock.ClockMark(lockstep_clock.READY, self.vid, k, bus.sent - self.fences,
                                        arrived)
        self.clock.send(lockstep_clock.encode_mark(mark))

    def fence(self, bus) -> None:
        """A fence on Zenoh (comms/lockstep_clock.py): the router starts this vehicle only
        once it has it, i.e. once this vehicle's subscription reaches the router."""
        bus.send(encode(GammaMessage(self.vid, 0, 0.0, 0.0, READY)))
        self.fences += 1

    def poll(self, k: int) -> bool:
        """Take the router's marks for ticks >= k; True if one came (junk is counted, and
        is no sign of the router: it must not hold back the re-sent READY nor the stall
        timer)."""
        got = False
        for datagram, address in self.clock.recv_from(RESEND_READY_S):
            if address != self.router_clock:   # marks count only from the router's socket
                self.rejected["wrong_address"] += 1
                continue
            try:
                mark = lockstep_clock.decode_mark(datagram)
            except DecodeError as exc:
                self.rejected[exc.reason] += 1
                continue
            if mark.kind == lockstep_clock.READY or mark.vehicle_id != self.vid:
                self.rejected["not_for_this_vehicle"] += 1
            elif mark.kind == lockstep_clock.END:   # tick mark.tick is past the run's end
                self.end_tick = mark.tick if self.end_tick is None else min(self.end_tick, mark.tick)
                got = True
            else:
                got = True
                if mark.tick >= k:  # with lookahead, marks of later ticks come early
                    self.release_counts[mark.tick] = mark.count
        return got

    def ended(self, k: int) -> bool:
        """END has come for a tick <= k."""
        return self.end_tick is not None and k >= self.end_tick

    def due_count(self, k: int, taken: int, available: int) -> int:
        """How many of the rx payloads not yet taken tick k takes: RELEASE(k)'s count."""
        return self.release_counts.pop(k) - taken

    def finish(self, proc) -> None:
        """Once the plant has integrated the last tick (its next measurement is in): a
        run until the path end disarms and shuts the vehicle down, a fixed duration
        sends the end-of-run mark."""
        if proc.node.tick is not None:
            proc.await_measurement(proc.node.tick + 1)
        if proc.until_path_end:
            proc.shut_down_plant()
        else:
            proc.send_end_mark()

    def loop_extra(self, time_split: dict) -> dict:
        """Where the lockstep wall time went, for the loop's statistics."""
        return {k: round(v, 4) for k, v in time_split.items()}

    def counters(self) -> dict:
        return {**self.clock.stats(), "rejected": dict(self.rejected)}

    def close(self) -> None:
        self.clock.close()


class RealtimeTime:
    kinds = (STATE, ACK, LOST, STOP, CLOCK, JOINED)

    def __init__(self, vehicle_id: int, dt_us: int, router_timeout_s: float = 5.0):
        self.vid, self.dt_us = vehicle_id, dt_us
        self.mission = MissionClock(dt_us)
        self.router_timeout_s = router_timeout_s

    def router_news(self) -> str | None:
        """"silent" / "back" when the router's CLOCKs stop or come again (comms/mission_time.py)."""
        return self.mission.router_news(time.time(), self.router_timeout_s)

    def now_s(self, tick: int | None) -> float | None:
        """The mission time now, for the inbox filter's future-stamp check (a forged
        message stamped ahead, to lock the genuine sender's later ones out, is dropped);
        None before the epoch is known."""
        epoch = self.mission.epoch
        return None if epoch is None else time.time() - epoch

    def max_tick(self, intake) -> int | None:
        """The mission's tick now and the slack; None before the epoch is known (no
        measurement is used before the mission starts)."""
        if self.mission.epoch is None:
            return None
        return self.mission.tick_at(time.time()) + 1 + AHEAD_TICKS

    def last_seq(self) -> int:
        """The highest sequence number the router has had from this vehicle."""
        return self.mission.last_seq

    def ready(self, bus, k: int, arrived: int) -> None:
        """READY(k), carrying the mission epoch (a restarted router takes it up)."""
        bus.send(encode(GammaMessage(self.vid, k, k * self.dt_us * 1e-6, self.mission.epoch or 0.0,
                                     READY, ack_seq=arrived)))

    def due_count(self, k: int, taken: int, available: int) -> int:
        return available   # everything received

    def finish(self, proc) -> None:
        if proc.until_path_end:   # the plant's loop has stopped with the router's STOP
            proc.shut_down_plant()

    def loop_extra(self, time_split: dict) -> dict:
        return {}

    def counters(self) -> dict:
        return {"mission": self.mission.stats()}

    def close(self) -> None:
        pass

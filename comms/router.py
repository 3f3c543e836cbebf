"""The router's logic, transport-agnostic: decode, channel model, lockstep marks.

Lockstep (docs/design.md section 5; marks in comms/lockstep_clock.py): a vehicle puts its
gamma messages of tick k-1 on its ``tx`` key, then sends READY(k, count). Once every
vehicle is READY(k) and the router holds each one's ``count`` payloads, all messages
of tick k-1 are in: the router releases every copy due by t_k to its destination,
then a RELEASE(k, count) mark to every vehicle naming how many payloads it has been
given so far: a vehicle holding RELEASE(k) and that many payloads holds everything
due to it by t_k.
The end (runtime/run_end.py): each READY carries the sender's arrival tick; once the
run's last tick K is known, nothing due after t_(K+1) is released and each vehicle
gets END(K+1) in place of RELEASE(K+1).
Real time: copies are released when the wall clock reaches their due time.
"""
from __future__ import annotations

from collections import Counter
from typing import NamedTuple

from comms.channel import Channel
from comms.lockstep_clock import END, RELEASE, ClockMark
from comms.messages import ACK, HELLO, READY, STATE, DecodeError, decode, decode_truth
from runtime.run_end import RunEnd


class Release(NamedTuple):
    """What the router sends now: gamma payload copies (Zenoh) and clock marks (UDP)."""

    data: list      # (destination id, payload)
    marks: list     # (destination id, ClockMark RELEASE or END)


READY_AHEAD_US = 10_000_000   # real time: how far a READY may run ahead of the router's clock
SEQ_REGRESS = 8   # a sender's seq this far below its highest: another sender with its identity


def _nothing() -> Release:
    return Release([], [])


class RouterCore:
    """``positions_needed``: the channel has distance-dependent delays, so a message
    is scheduled only once the plants' true positions at its sender's tick are in
    (``on_truth``); it then waits in ``deferred``. ``end``: when the run ends (a
    ``RunEnd`` with this router's lookahead; None: never, releases are unbounded)."""

    def __init__(self, channel: Channel, vehicle_ids, dt_us: int, positions_needed: bool = False,
                 end: RunEnd | None = None):
        self.channel = channel
        self.ids = tuple(sorted(vehicle_ids))
        self.dt_us = dt_us
        self.ready: dict[int, int] = {}
        self.released_tick = -1
        self.rejected: Counter[str] = Counter()
        self.received: Counter[int] = Counter()    # payloads from each tx key, fences aside
        self.last_seq: dict[int, int] = {}          # the highest seq had from each vehicle
        self.hellos: list[int] = []                 # real time: HELLOs not yet answered
        self.epochs: dict[int, tuple[float, int]] = {}   # real time: (epoch, tick) READY said
        self.delivered: Counter[int] = Counter()   # copies given to each rx key
        self.held: dict[int, tuple[int, int]] = {}  # vehicle -> READY (tick, count) ahead of its data
        self.fenced: set[int] = set()               # vehicles whose Zenoh fence is in
        self.marks: dict[int, dict[int, ClockMark]] = {i: {} for i in self.ids}  # id -> tick -> mark
        # Lookahead: nothing sent after READY(r) is due before t_(r+1) + min delay, so
        # RELEASE(r + L) is safe as soon as every vehicle is READY(r).
        self.lookahead = channel.min_delay_us() // dt_us
        self.end = end
        self.positions_needed = positions_needed
        self.truth: dict[int, dict[int, tuple[float, float]]] = {}   # tick -> id -> (x, y)
        self.deferred: list[tuple] = []
        if positions_needed:
            # a message stamped t_(k+1) was computed at tick k: the positions then
            channel.positions = lambda t_s: self.truth[round(t_s * 1e6) // dt_us - 1]

    def latest_positions(self) -> dict[int, tuple[float, float]]:
        """Real time: each vehicle's newest true position."""
        out = {}
        for tick in sorted(self.truth):
            out.update(self.truth[tick])
        return out

    def on_truth(self, vehicle_id: int, payload: bytes, realtime: bool = False) -> Release:
        try:
            tick, x, y = decode_truth(payload)
        except DecodeError as exc:
            self.rejected[f"truth_{exc.reason}"] += 1
            return _nothing()
        self.truth.setdefault(tick, {})[vehicle_id] = (x, y)
        if realtime:
            for old in [t for t in self.truth if t < tick - 1]:
                del self.truth[old]
            return _nothing()
        return self._release_ready()

    def on_payload(self, vehicle_id: int, payload: bytes, now_us: int | None = None) -> Release:
        """Handle one payload from ``vehicle_id``'s tx key (counted in ``received``
        unless it is the vehicle's READY).

        ``now_us`` (real time only): the router clock the delay counts from. A READY
        gamma message is the vehicle's lockstep fence (not counted: the vehicle
        repeats it until its first RELEASE); in real time it reports progress."""
        try:
            msg = decode(payload)
        except DecodeError as exc:
            self.received[vehicle_id] += 1
            self.rejected[exc.reason] += 1
            return self._unhold(vehicle_id)
        if msg.kind == READY and msg.sender == vehicle_id:   # not counted: may be repeated
            if now_us is not None:
                if msg.gamma > 0.0:   # the mission epoch it keeps time by (messages.py)
                    self.epochs[vehicle_id] = (msg.gamma, msg.seq)
                # progress no vehicle can have made yet (its clock started with ours,
                # give or take the start-up) is a forgery or a bug: it cannot end the run
                if msg.seq * self.dt_us > now_us + READY_AHEAD_US:
                    self.rejected["future_ready"] += 1
                    return _nothing()
                self.ready[vehicle_id] = max(msg.seq, self.ready.get(vehicle_id, -1))
                # ack_seq: 1 + the tick its target reached the path's end (0: not yet)
                if msg.ack_seq and self.end is not None and msg.ack_seq <= msg.seq:
                    self.end.arrive(vehicle_id, msg.ack_seq - 1)
                return _nothing()
            self.fenced.add(vehicle_id)
            return self._unhold(vehicle_id)
        if msg.kind == HELLO and msg.sender == vehicle_id and now_us is not None:
            self.hellos.append(vehicle_id)   # real time: it asks for the mission time
            return _nothing()
        self.received[vehicle_id] += 1
        if msg.sender != vehicle_id:
            self.rejected["sender_mismatch"] += 1
        elif msg.kind in (STATE, ACK):
            last = self.last_seq.get(vehicle_id, 0)
            if msg.seq > last:
                self.last_seq[vehicle_id] = msg.seq
            elif msg.seq < last - SEQ_REGRESS:   # numbers gone back: two senders, one identity?
                self.rejected["seq_regress"] += 1   # (counted; the channel still carries it)
            args = (msg.sender, msg.seq, msg.kind, round(msg.t_send * 1e6), payload, now_us, msg.dst)
            if now_us is None and not self._stamp_in_window(vehicle_id, args[3]):
                return self._unhold(vehicle_id)
            if self.positions_needed and now_us is None:
                self.deferred.append(args)
            else:
                self.channel.submit(*args)
        else:
            self.rejected["unexpected_kind"] += 1
        return self._unhold(vehicle_id)

    def _stamp_in_window(self, vehicle_id: int, t_send_us: int) -> bool:
        """Lockstep: a vehicle's message of tick k is stamped t_(k+1), and the router has had
        its READY(k - lookahead) at least and READY(k) at most (k >= 0), so an honest stamp
        lies in [t_(max(ready, 0) + 1), t_(max(ready, 0) + 1 + lookahead)]; the upper bound
        taken is t_(ready + 2 + lookahead), the same before the first READY (ready = -1)
        and a tick of slack after it. One outside (a forgery or a bug) is refused and
        counted: an older one would ask for true positions long gone, a newer one would
        wait here for ever."""
        ready = self.ready.get(vehicle_id, -1)
        if t_send_us < (max(ready, 0) + 1) * self.dt_us:
            self.rejected["stale_stamp"] += 1
            return False
        if t_send_us > (ready + 2 + self.lookahead) * self.dt_us:
            self.rejected["future_stamp"] += 1
            return False
        return True

    def on_ready(self, vehicle_id: int, tick: int, count: int, arrived: int = 0) -> Release:
        """Lockstep READY(tick, count) from ``vehicle_id``'s clock socket.

        Acted on once ``count`` payloads from it are in (held until then). A repeated
        READY(k) is answered with the marks of ticks >= k again (one may have been
        lost); an older one is counted as stale. ``arrived``: 1 + the tick its target
        arrived at (0: not yet); a fact, kept from the first READY that says it."""
        if arrived and self.end is not None and arrived <= tick:
            self.end.arrive(vehicle_id, arrived - 1)
        last = self.ready.get(vehicle_id, -1)
        if tick < last:
            self.rejected["stale_ready"] += 1
            return _nothing()
        if tick == last:
            return Release([], [(vehicle_id, m)
                                for t, m in sorted(self.marks[vehicle_id].items()) if t >= tick])
        if count > self.received[vehicle_id] or vehicle_id not in self.fenced:
            if tick >= self.held.get(vehicle_id, (-1, 0))[0]:
                self.held[vehicle_id] = (tick, count)
            return _nothing()
        self.held.pop(vehicle_id, None)
        self.ready[vehicle_id] = tick
        marks = self.marks[vehicle_id]
        for old in [t for t in marks if t < tick]:  # it has had RELEASE(tick - 1)
            del marks[old]
        return self._release_ready()

    def _unhold(self, vehicle_id: int) -> Release:
        held = self.held.get(vehicle_id)
        if held is not None and self.received[vehicle_id] >= held[1] and vehicle_id in self.fenced:
            return self.on_ready(vehicle_id, *held)
        return _nothing()

    def _release_ready(self) -> Release:
        out = _nothing()
        if len(self.ready) < len(self.ids):
            return out
        r = min(self.ready.values())
        if self.positions_needed and not self._schedule_deferred(r):
            return out
        tick = r + self.lookahead
        limit = None if self.end is None else self.end.limit()
        if limit is not None:
            tick = min(tick, limit)   # nothing due after t_(K+1)
        while self.released_tick < tick:
            self.released_tick += 1
            copies = self.channel.release(self.released_tick * self.dt_us)
            out.data.extend(copies)
            for dst, _ in copies:
                self.delivered[dst] += 1
            kind = END if self.released_tick == limit else RELEASE
            for i in self.ids:
                mark = ClockMark(kind, i, self.released_tick, self.delivered[i])
                self.marks[i][self.released_tick] = mark
                out.marks.append((i, mark))
        return out

    def ended(self) -> bool:
        """Lockstep: END is out and every vehicle has finished the last tick."""
        return self.end is not None and self.released_tick >= self.end.limit() \
            and self.all_ready(self.released_tick)

    def _schedule_deferred(self, r: int) -> bool:
        """Schedule the deferred messages stamped <= t_r once truth at tick r-1 is in."""
        if r >= 1 and len(self.truth.get(r - 1, {})) < len(self.ids):
            return False
        limit = r * self.dt_us
        now = [a for a in self.deferred if a[3] <= limit]
        self.deferred = [a for a in self.deferred if a[3] > limit]
        for args in now:
            self.channel.submit(*args)
        for old in [t for t in self.truth if t < r - 2]:
            del self.truth[old]
        return True

    def all_ready(self, tick: int, excluding=()) -> bool:
        """Every vehicle (but ``excluding``: the lost ones, in real time) reached ``tick``."""
        return all(self.ready.get(i, -1) >= tick for i in self.ids if i not in excluding)

"""The channel model the router applies to every gamma message (docs/design.md section 6).

Pure and deterministic: the same object runs inside the router process and inside
the in-process bus, so both deliver the same messages at the same sim times. Time
is integer microseconds of sim time. Each message submitted produces one ledger
record per destination; every record ends as ``delivered`` (with its time),
``dropped:<reason>`` or ``in_flight`` when the run ends. ``ledger`` holds the records
not yet taken out by ``take_settled`` (all of them unless a run streams its ledger to
disk, which bounds memory by the messages in flight rather than the run's length).
"""
from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass
from pathlib import Path


@dataclass(slots=True)
class LedgerRecord:
    src: int
    dst: int
    seq: int
    kind: int
    t_send: float            # [s] sim time stamped by the sender
    t_due: float             # [s] sim time the channel delivers it (NaN if dropped)
    t_deliver: float | None = None
    fate: str = "in_flight"

    def as_dict(self) -> dict:
        return {"src": self.src, "dst": self.dst, "seq": self.seq, "kind": self.kind,
                "t_send": self.t_send, "t_due": None if math.isnan(self.t_due) else self.t_due,
                "t_deliver": self.t_deliver, "fate": self.fate}


class Channel:
    """Topology plus the impairments of every directed link (``comms.impairments``).

    ``links[(src, dst)]`` is the ``Link`` of that direction (absent: perfect link).
    ``positions(t_s)`` (optional) gives true positions {id: (x, y)} for distance-
    dependent delays; it is ground truth, which only the channel and metrics see.
    """

    def __init__(self, recipients: dict[int, tuple[int, ...]], links: dict | None = None,
                 positions=None):
        self.recipients = recipients
        self.links = links or {}
        self.positions = positions
        self.ledger: list[LedgerRecord] = []
        self._heap: list[tuple] = []   # (t_due_us, submission order, record, payload)
        self._order = 0
        self._fates = {"submitted": 0, "delivered": 0, "dropped": 0}

    def min_delay_us(self) -> int:
        """Smallest delay any copy can get: the lockstep router's lookahead."""
        if any(pair not in self.links for s, dsts in self.recipients.items() for pair in
               ((s, d) for d in dsts)):
            return 0
        return max(0, round(1e6 * min((l.delay.minimum() for l in self.links.values()),
                                      default=0.0)))

    def _range(self, src: int, dst: int, t_s: float) -> float:
        if self.positions is None:
            return math.nan
        pos = self.positions(t_s)
        (xa, ya), (xb, yb) = pos[src], pos[dst]
        return math.hypot(xa - xb, ya - yb)

    def _open_records(self, sender: int, seq: int, kind: int, t_send_us: int,
                      dst: int) -> list[LedgerRecord]:
        """A ledger record per copy of a message (``dst`` = 0: one per neighbour), each
        counted submitted; one for a vehicle that is not a neighbour is dropped at once.
        The neighbours' records, in order, their fates still to decide."""
        allowed = self.recipients.get(sender, ())
        out = []
        for to in (allowed if dst == 0 else (dst,)):
            rec = LedgerRecord(sender, to, seq, kind, t_send_us * 1e-6, math.nan)
            self.ledger.append(rec)
            self._fates["submitted"] += 1
            if to in allowed:
                out.append(rec)
            else:
                rec.fate = "dropped:not_neighbour"
                self._fates["dropped"] += 1
        return out

    def submit(self, sender: int, seq: int, kind: int, t_send_us: int, payload: bytes,
               t_ref_us: int | None = None, dst: int = 0) -> None:
        """Decide the fate of a copy of ``payload`` for each recipient of ``sender``
        (``dst`` = 0: every neighbour; otherwise that one vehicle, if a neighbour).

        Delays count from ``t_ref_us``: the send stamp (lockstep, default) or, in real
        time, the router's own clock at receipt.
        """
        ref = t_send_us if t_ref_us is None else t_ref_us
        t_send = t_send_us * 1e-6
        for rec in self._open_records(sender, seq, kind, t_send_us, dst):
            to = rec.dst
            link = self.links.get((sender, to))
            reason, delay_s = (None, 0.0) if link is None else \
                link.decide(t_send, self._range(sender, to, t_send) if self.positions else math.nan)
            if reason is not None:
                rec.fate = f"dropped:{reason}"
                self._fates["dropped"] += 1
                continue
            t_due_us = ref + round(delay_s * 1e6)
            rec.t_due = t_due_us * 1e-6
            self._order += 1
            heapq.heappush(self._heap, (t_due_us, self._order, rec, payload))

    def next_due_us(self) -> int | None:
        return self._heap[0][0] if self._heap else None

    def release(self, t_now_us: int, t_deliver_s: float | None = None):
        """Pop every copy due by ``t_now_us`` in (due time, submission) order.

        Returns ``[(dst, payload)]``; ``t_deliver_s`` is what the ledger records as
        the delivery time (the sim time it reaches the vehicle; default t_now).
        """
        out = []
        while self._heap and self._heap[0][0] <= t_now_us:
            t_due_us, _, rec, payload = heapq.heappop(self._heap)
            self._fates["delivered"] += 1
            # lockstep: delivered at exactly the drawn time (the vehicle acts on it at
            # its first tick at or after it); real time: when the router sent it
            rec.t_deliver = t_due_us * 1e-6 if t_deliver_s is None else t_deliver_s
            rec.fate = "delivered"
            out.append((rec.dst, payload))
        return out

    def sorted_ledger(self) -> list[LedgerRecord]:
        """The ledger in a canonical order (send time, sender, seq, kind, destination):
        arrival order at a router differs between runs, the records do not."""
        return sorted(self.ledger, key=_canonical)

    def take_settled(self, t_horizon_s: float) -> list[LedgerRecord]:
        """Take out of ``ledger``, in canonical order, the records sent before
        ``t_horizon_s`` (the caller's promise: nothing sent earlier is still to come)
        and before any record still in flight. Successive batches concatenate to
        ``sorted_ledger()`` of the whole run; ``math.inf`` takes the rest."""
        horizon = min((r.t_send for r in self.ledger if r.fate == "in_flight"), default=math.inf)
        horizon = t_horizon_s if t_horizon_s == math.inf else min(horizon, t_horizon_s)
        out = [r for r in self.ledger if r.t_send < horizon]
        if out:
            self.ledger = [r for r in self.ledger if r.t_send >= horizon]
        return sorted(out, key=_canonical)

    def counts(self) -> dict[str, int]:
        """Fates of every record submitted so far (taken out of ``ledger`` or not)."""
        f = self._fates
        return {"messages_submitted": f["submitted"], "messages_delivered": f["delivered"],
                "messages_dropped": f["dropped"],
                "messages_in_flight": f["submitted"] - f["delivered"] - f["dropped"]}


def _canonical(r: LedgerRecord):
    return (r.t_send, r.src, r.seq, r.kind, r.dst)


class LedgerFile:
    """``router.jsonl``: ledger records appended as JSON lines, flushed per batch. A
    router started again in the same run directory appends to its predecessor's ledger
    (a line the killed one left cut is closed first, so it stays one bad line)."""

    def __init__(self, path):
        path = Path(path)
        torn = path.is_file() and path.stat().st_size > 0 and _last_byte(path) != b"\n"
        self._file = open(path, "a")
        if torn:
            self._file.write("\n")

    def write(self, records) -> None:
        for rec in records:
            self._file.write(json.dumps(rec.as_dict()) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _last_byte(path: Path) -> bytes:
    with open(path, "rb") as f:
        f.seek(-1, 2)
        return f.read(1)

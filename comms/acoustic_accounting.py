"""What the acoustic medium counts (comms/acoustic_medium.py): frames, airtime, receive
time, energy and losses per vehicle, and the channel's utilisation.

Times are integer microseconds of sim time; the summary is in seconds and joules.
A vehicle's receive time is the measure of the union of the receptions at its modem
of every other vehicle's frames (the modem hears the whole fleet; the topology only
decides who keeps a message), less the time it transmits then (half duplex). Energy
[J] = P_tx t_tx + P_rx t_rx + P_idle (t_end - t_tx - t_rx), the modem's powers [W].
"""
from __future__ import annotations

LOSS_CAUSES = ("collided", "snr", "half_duplex", "replaced")


def clipped(intervals, t_end: int) -> list[tuple[int, int]]:
    """``intervals`` [(begin, end)] cut to [0, t_end]; the empty ones left out."""
    return [(max(b, 0), min(e, t_end)) for b, e in intervals if min(e, t_end) > max(b, 0)]


def merged(intervals) -> list[tuple[int, int]]:
    """The union of ``intervals`` as a sorted list of disjoint intervals."""
    out: list[list[int]] = []
    for b, e in sorted(intervals):
        if out and b <= out[-1][1]:
            out[-1][1] = max(out[-1][1], e)
        else:
            out.append([b, e])
    return [(b, e) for b, e in out]


def measure(disjoint) -> int:
    return sum(e - b for b, e in disjoint)


def union_measure(intervals, t_end: int) -> int:
    """Measure of the union of ``intervals`` [(begin, end)] clipped to [0, t_end]."""
    return measure(merged(clipped(intervals, t_end)))


def intersection(a, b) -> list[tuple[int, int]]:
    """The overlaps of two sorted lists of disjoint intervals (two pointers)."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


class Accounting:
    def __init__(self, ids):
        self.ids = tuple(ids)
        self.tx = {i: [] for i in ids}         # (start, end) of each transmission
        self.rx = {i: [] for i in ids}         # (begin, end) of each reception at the modem
        self.replacements = dict.fromkeys(ids, 0)
        self.got = dict.fromkeys(ids, 0)
        self.losses = {i: dict.fromkeys(LOSS_CAUSES, 0) for i in ids}

    def transmitted(self, sender: int, start: int, end: int) -> None:
        self.tx[sender].append((start, end))

    def heard(self, receiver: int, begin: int, end: int) -> None:
        self.rx[receiver].append((begin, end))

    def delivered(self, receiver: int) -> None:
        self.got[receiver] += 1

    def replaced(self, sender: int) -> None:
        self.replacements[sender] += 1

    def lost(self, receiver: int, cause: str) -> None:
        self.losses[receiver][cause] += 1

    def summary(self, t_end_us: int, modem) -> dict:
        """Totals and ``per_vehicle`` over [0, t_end_us]; losses counted per recipient."""
        per, tx_total = {}, 0
        span = max(t_end_us, 0)
        # frames that started within the run (the run's last step, at t_end itself, may
        # launch one: it is on the air after the run, like its airtime)
        sent = {i: sum(start < span for start, _ in self.tx[i]) for i in self.ids}
        for i in self.ids:
            tx = merged(clipped(self.tx[i], span))
            heard = merged(clipped(self.rx[i], span))
            tx_us = measure(tx)
            rx_us = measure(heard) - measure(intersection(heard, tx))   # half duplex
            idle_us = max(0, span - tx_us - rx_us)
            tx_total += tx_us
            per[i] = {"frames_sent": sent[i], "frames_replaced": self.replacements[i],
                      "frames_delivered": self.got[i], "airtime_s": round(tx_us * 1e-6, 6),
                      "receive_s": round(rx_us * 1e-6, 6),
                      "energy_j": round((modem.tx_power_w * tx_us + modem.rx_power_w * rx_us
                                         + modem.idle_power_w * idle_us) * 1e-6, 6),
                      "losses": dict(self.losses[i])}
        every_tx = [iv for i in self.ids for iv in self.tx[i]]
        losses = {c: sum(p["losses"][c] for p in per.values()) for c in LOSS_CAUSES}
        return {"airtime_s": round(tx_total * 1e-6, 6),
                "channel_utilization": union_measure(every_tx, span) / span if span else 0.0,
                "collisions": losses["collided"],
                "energy_j": round(sum(p["energy_j"] for p in per.values()), 6),
                "frames_sent": sum(sent.values()),
                "frames_delivered": sum(self.got.values()),
                "frames_replaced": sum(self.replacements.values()),
                "losses": losses, "per_vehicle": {str(i): p for i, p in per.items()}}


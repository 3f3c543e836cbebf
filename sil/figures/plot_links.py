"""Link events of a run: sends, deliveries and drops per directed link.

One row per directed link ``src -> dst``; a thin line joins each message's send to
its delivery (its length is the delay), a dot marks the delivery, a red cross a
drop at its send time (the reason in the legend), a grey mark one still in flight
at the end. Reads the ledger records (``router.jsonl`` rows as dicts). The time axis
spans the whole run (``duration_s``), not only the span of its messages, so a quiet end
of the run shows as such.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from sil.figures.plots import _new_fig, _save

MAX_RECORDS = 20_000   # a long run's figure shows every k-th record (said in its title)


def read_ledger(path: Path, max_records: int = MAX_RECORDS) -> tuple[list[dict], int]:
    """(every k-th record of ``router.jsonl``, k): at most about ``max_records`` of them,
    read line by line, so a long run's ledger never sits in memory whole."""
    with Path(path).open() as f:
        n = sum(1 for _ in f)
    k = max(1, math.ceil(n / max_records))
    with Path(path).open() as f:
        return [json.loads(line) for i, line in enumerate(f) if i % k == 0], k

KIND_NAMES = {0: "gamma", 1: "reply"}
DROP_MARKERS = {"loss": "x", "outage": "s", "rate_limit": "d", "not_neighbour": "+"}


def plot_links(out_png, ledger: list[dict], title: str = "",
               duration_s: float | None = None) -> str:
    """Write the links figure of ``ledger`` to ``out_png``; time axis 0..``duration_s`` [s]
    (0..last event without it). Returns the path."""
    links = sorted({(r["src"], r["dst"]) for r in ledger})
    fig = _new_fig((11.0, 1.0 + 0.55 * max(1, len(links))))
    ax = fig.add_subplot()
    row = {link: k for k, link in enumerate(links)}
    seen = set()

    def label(name):
        if name in seen:
            return None
        seen.add(name)
        return name

    segs = {0: [], 1: []}
    for r in ledger:
        y = row[(r["src"], r["dst"])] + (0.12 if r["kind"] == 1 else -0.12)
        if r["fate"] == "delivered":
            segs[r["kind"] if r["kind"] in segs else 0].append(((r["t_send"], y), (r["t_deliver"], y)))
    from matplotlib.collections import LineCollection
    for kind, color in ((0, "tab:blue"), (1, "tab:green")):
        if segs[kind]:
            ax.add_collection(LineCollection(segs[kind], colors=color, linewidths=0.8, alpha=0.6))
            xs = [b[0] for _, b in segs[kind]]
            ys = [b[1] for _, b in segs[kind]]
            ax.plot(xs, ys, "o", ms=2.5, color=color, label=f"{KIND_NAMES[kind]} delivered")
    marks: dict[str, list] = {}   # one artist per kind of mark, however many records
    for r in ledger:
        y = row[(r["src"], r["dst"])] + (0.12 if r["kind"] == 1 else -0.12)
        if r["fate"].startswith("dropped:") or r["fate"] == "in_flight":
            marks.setdefault(r["fate"], []).append((r["t_send"], y))
    for fate, pts in sorted(marks.items()):
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        if fate == "in_flight":
            ax.plot(xs, ys, "|", ms=7, color="grey", ls="none", label=label("in flight at end"))
        else:
            reason = fate.split(":", 1)[1]
            ax.plot(xs, ys, DROP_MARKERS.get(reason, "x"), ms=5, color="tab:red", ls="none",
                    label=label(f"dropped: {reason}"))
    ax.set_yticks(range(len(links)), [f"{s} → {d}" for s, d in links])
    ax.set_ylim(-0.6, len(links) - 0.4)
    ax.set_xlabel("time [s]")
    ax.set_title(title or "link events (line: send → delivery)")
    ax.grid(True, axis="x", alpha=0.3)
    ax.autoscale(axis="x")
    if duration_s is not None:
        last = max((max(r["t_send"], r.get("t_deliver") or 0.0) for r in ledger), default=0.0)
        ax.set_xlim(0.0, max(float(duration_s), last))
    if seen or any(segs.values()):
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _save(fig, out_png)

"""The figure of tools/acoustic_study.py: four panels from its rows (the CSV's points)."""
from __future__ import annotations

from pathlib import Path

# scheme colours: event-triggered by estimator, then the two periodic baselines
SCHEME_COLOURS = {"anchor": "tab:blue", "per_link": "tab:orange", "degree": "tab:green",
                  "nominal": "tab:purple", "fleet": "tab:brown",
                  "periodic": "0.2", "every_slot": "tab:red"}
MEDIUM_MARKERS = {"s2c-tdma-1s": "o", "s2c-tdma-2s": "s", "s2c-tdma-4s": "D",
                  "s2c-tdma-8s": "^", "fsk-tdma-4s": "P", "fsk-tdma-8s": "X",
                  "s2c-aloha": "v", "fsk-aloha": "*"}
MODEM_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _scheme(r) -> str:
    return r["estimator"] if r["scheme"] == "event" else r["scheme"]


def _cost_panel(ax, rows, x_key, xlabel, title):
    from matplotlib.lines import Line2D
    pts = [r for r in rows if r["scheme"] in ("event", "periodic", "every_slot")]
    for r in pts:
        c = SCHEME_COLOURS.get(_scheme(r), "k")
        filled = r["scenario"] == "paper"
        ax.plot([max(r[x_key], 1e-3)], [max(r["coordination_error_final"], 1e-3)],
                ls="none", marker=MEDIUM_MARKERS.get(r["medium"], "o"), ms=7,
                mfc=c if filled else "none", mec=c, mew=1.3, alpha=0.85)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("coordination error at the end, xi_final [m]")
    ax.set_title(title, fontsize=10, loc="left")
    ax.grid(True, which="both", alpha=0.3)
    schemes = list(dict.fromkeys(_scheme(r) for r in pts))
    media = list(dict.fromkeys(r["medium"] for r in pts))
    names = {"periodic": "periodic at the event budget", "every_slot": "periodic, every slot"}
    h1 = [Line2D([], [], ls="none", marker="o", color=SCHEME_COLOURS.get(s, "k"),
                 label=names.get(s, f"event-triggered, {s}")) for s in schemes]
    h2 = [Line2D([], [], ls="none", marker=MEDIUM_MARKERS.get(m, "o"), color="0.4",
                 label=m) for m in media]
    h3 = [Line2D([], [], ls="none", marker="o", color="0.4", label="paper, 3 vehicles"),
          Line2D([], [], ls="none", marker="o", mfc="none", mec="0.4",
                 label="5-vehicle chain")]
    return h1, h2 + h3


def sampled_crossing(pts, p: float) -> float:
    """The range [m] where the sampled FER curve ``pts`` (sorted by range) reaches ``p``,
    interpolated in log range (tools/acoustic_study.fer_crossing bisects the model)."""
    import math
    for a, b in zip(pts, pts[1:]):
        if a["fer"] < p <= b["fer"]:
            w = (p - a["fer"]) / (b["fer"] - a["fer"])
            return 10 ** ((1 - w) * math.log10(a["range_m"]) + w * math.log10(b["range_m"]))
    return math.nan


def _range_panel(ax, rows):
    rng = [r for r in rows if r["scheme"] == "range"]
    modems = list(dict.fromkeys(r["modem"] for r in rng))
    twin = ax.twinx()
    for i, m in enumerate(modems):
        c = MODEM_COLOURS[i % len(MODEM_COLOURS)]
        pts = sorted((r for r in rng if r["modem"] == m), key=lambda r: r["range_m"])
        x = [r["range_m"] for r in pts]
        ax.plot(x, [r["fer"] for r in pts], color=c, lw=1.8, label=f"{m}: FER")
        twin.plot(x, [r["snr_db"] for r in pts], color=c, lw=1.0, ls="--",
                  label=f"{m}: SNR")
        for p, ls in ((0.01, ":"), (0.5, "-.")):
            r = sampled_crossing(pts, p)
            ax.axvline(r, color=c, lw=0.9, ls=ls)
            ax.annotate(f"{p:.0%}: {r / 1e3:.2f} km", (r, p), textcoords="offset points",
                        xytext=(-4, 6 + 10 * i), ha="right", fontsize=7, color=c)
    ax.axhline(0.01, color="0.5", lw=0.6, ls=":")
    ax.axhline(0.5, color="0.5", lw=0.6, ls="-.")
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("range between modems [m]")
    ax.set_ylabel("frame error probability of an 18-byte frame (solid)")
    twin.set_ylabel("received SNR in the modem's band [dB] (dashed)")
    twin.axhline(0, color="0.6", lw=0.5)
    ax.set_title("(c) where frames fail: FER and SNR over range (example ambient: "
                 "shipping 0.5, wind 5 m/s, k = 1.5)", fontsize=10, loc="left")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="center left")


def _delay_panel(ax, rows):
    delay = [r for r in rows if r["scheme"].startswith("delay_")]
    if not delay:
        ax.set_axis_off()
        return
    labels = list(dict.fromkeys(f"{r['scheme'][6:]}\n{r['case'] or 'paper'}" for r in delay))
    media = list(dict.fromkeys(r["medium"] for r in delay))
    w = 0.8 / (2 * len(media))
    for j, md in enumerate(media):
        by = {f"{r['scheme'][6:]}\n{r['case'] or 'paper'}": r for r in delay
              if r["medium"] == md}
        for k, (key, hatch, what) in enumerate((("coordination_error_final", "", "xi_final"),
                                                ("estimator_desync_p99", "//",
                                                 "desync p99"))):
            xs = [i + (2 * j + k - len(media) + 0.5) * w for i in range(len(labels))]
            ys = [max(by[lb][key], 1e-3) if lb in by else 0 for lb in labels]
            ax.bar(xs, ys, w, color=MODEM_COLOURS[j], hatch=hatch, edgecolor="k", lw=0.5,
                   alpha=0.6 if hatch else 0.9, label=f"{md}: {what}")
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("[m] (log)")
    ax.set_xlabel("Sec. 4.3 delay protocol / its timings (paper's, or rescaled to the TDMA cycle)")
    ax.set_title("(d) delay protocols under TDMA, paper scenario, anchor: xi_final and the "
                 "estimator desync p99", fontsize=10, loc="left")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=7)


def plot(rows, out: Path, title: str) -> None:
    from sil.figures.plots import _new_fig, _save
    fig = _new_fig((15.0, 11.5))
    (a, b), (c, d) = fig.subplots(2, 2)
    _cost_panel(a, rows, "airtime_s", "airtime of the whole fleet over the run [s]",
                "(a) coordination error against airtime")
    h1, h2 = _cost_panel(b, rows, "energy_j",
                         "modem energy of the whole fleet over the run [J]",
                         "(b) coordination error against energy")
    a.legend(handles=h1, fontsize=7, loc="lower left", title="scheme (colour)",
             title_fontsize=7)
    b.legend(handles=h2, fontsize=7, loc="lower left", ncol=2,
             title="medium (marker); filled: paper, hollow: 5-chain", title_fontsize=7)
    _range_panel(c, rows)
    _delay_panel(d, rows)
    fig.suptitle(title, fontsize=11)
    _save(fig, out)

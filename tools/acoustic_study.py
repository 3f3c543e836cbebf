"""Event-triggered CPF over the acoustic medium: coordination error against airtime and energy.

    python tools/acoustic_study.py --jobs 2 --out docs/figures/acoustic-study.png \\
        --csv /tmp/acoustic-study.csv                  # ~150 in-process runs, a few minutes
    python tools/acoustic_study.py --quick --out /tmp/a.png --csv /tmp/a.csv   # seconds

In process (as ``cpf run --mode inprocess``), on the paper's scenario
(configs/paper/strategy2-event.toml) and on a 5-vehicle chain (tools/fleet.py, with the
gentle turns of tools/estimator_table.py: radius 60 m, the run as long as the path), over
the media of MEDIA ([channel] medium = "acoustic", the ambient of
configs/examples/acoustic-tdma.toml): TDMA with slots of 1, 2, 4, 8 s on the fast
s2c_r_18_34 (0.26 s per 18-byte frame) and of 4, 8 s on micromodem_fsk (2.1 s per frame,
so it needs slot >= 3.1 s with its 1 s guard), and ALOHA on both. On every medium:
- event-triggered with each estimator (``coordination.estimator``);
- periodic at the event budget: every vehicle every k ticks, k chosen so the fleet's
  frames match the anchor event-triggered run's (tools/epsilon_tradeoff.period_ticks);
- periodic "every slot": at the control rate, so the medium's replacement keeps the
  newest gamma waiting and every TDMA slot carries a frame (ALOHA: back to back).
The Sec. 4.3 delay protocols (configs/paper/strategy2-delay-*.toml's [coordination], on the
paper's scenario: the acoustic medium replaces their per-link delays) with their own
parameters and rescaled to the TDMA delay (slot wait up to a cycle, plus airtime and
propagation). And the range at which frames fail: SNR and the medium's frame error
probability over range for each modem profile (comms.acoustic_physics, the example's
ambient). Writes one PNG (tools/acoustic_study_plot.py), a CSV of every point, and
prints Markdown tables.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot.core.coordinator import ESTIMATORS  # noqa: E402
from comms.acoustic_frames import COMPACT_SIZE  # noqa: E402 - the compact frame's bytes
from tools.epsilon_tradeoff import add_study_arguments, period_ticks, write_csv  # noqa: E402
from tools.estimator_table import PAPER, fleet_file, run_all, simulate_metrics  # noqa: E402

EXAMPLE = ROOT / "configs" / "examples" / "acoustic-tdma.toml"
SCENARIO = PAPER / "strategy2-event.toml"
# name: (modem, mac, slot_s, guard_s)
MEDIA = {"s2c-tdma-1s": ("s2c_r_18_34", "tdma", 1.0, 0.5),
         "s2c-tdma-2s": ("s2c_r_18_34", "tdma", 2.0, 0.5),
         "s2c-tdma-4s": ("s2c_r_18_34", "tdma", 4.0, 0.5),
         "s2c-tdma-8s": ("s2c_r_18_34", "tdma", 8.0, 0.5),
         "fsk-tdma-4s": ("micromodem_fsk", "tdma", 4.0, 1.0),
         "fsk-tdma-8s": ("micromodem_fsk", "tdma", 8.0, 1.0),
         "s2c-aloha": ("s2c_r_18_34", "aloha", None, None),
         "fsk-aloha": ("micromodem_fsk", "aloha", None, None)}
QUICK_MEDIA = ("s2c-tdma-1s", "s2c-tdma-4s")
DELAY_MEDIA = ("fsk-tdma-4s", "s2c-tdma-1s")
PROTOCOLS = ("naive", "handshake", "taumax")
RANGES_M = tuple(10 ** (1 + 3.5 * i / 299) for i in range(300))   # 10 m .. 31.6 km
RUN_KEYS = ("broadcasts_total", "coordination_error_final", "formation_error_rms_m",
            "formation_error_final_m", "estimator_desync_max", "estimator_desync_p99")
AC_KEYS = ("frames_sent", "frames_replaced", "airtime_s", "energy_j", "channel_utilization",
           "frame_airtime_s")
LOSSES = ("snr", "collided", "half_duplex")
FIELDS = ("scenario", "medium", "modem", "mac", "slot_s", "scheme", "estimator", "case",
          "periodic_rate_hz", "budget_frames", "seeds", *RUN_KEYS, *AC_KEYS,
          *(f"lost_{k}" for k in LOSSES), "range_m", "snr_db", "fer")


def ambient() -> dict:
    """The example's [channel.acoustic] settings other than modem, MAC and slots."""
    with EXAMPLE.open("rb") as f:
        ac = tomllib.load(f)["channel"]["acoustic"]
    return {k: ac[k] for k in ("encoding", "capture", "spreading_k", "shipping", "wind_mps")}


def medium_overrides(name: str) -> list[str]:
    modem, mac, slot, guard = MEDIA[name]
    out = ["channel.medium=acoustic", f"channel.acoustic.modem={modem}",
           f"channel.acoustic.mac={mac}",
           *(f"channel.acoustic.{k}={v}" for k, v in ambient().items())]
    if mac == "tdma":
        out += [f"channel.acoustic.slot_s={slot}", f"channel.acoustic.guard_s={guard}"]
    return out


def protocol_overrides(protocol: str, cycle_s: float | None = None,
                       airtime_s: float = 0.0) -> list[str]:
    """strategy2-delay-<protocol>.toml's [coordination] as overrides; with ``cycle_s``
    its timings rescaled to TDMA: one way takes airtime + propagation (0.2 s allowed)
    plus a slot wait of up to a cycle, so a round trip up to 2 (cycle + airtime + 0.2)
    plus the 0.1 s reply (tau_max_s, handshake_timeout_s), and the two directions
    differ by up to a cycle (handshake_margin_s)."""
    with (PAPER / f"strategy2-delay-{protocol}.toml").open("rb") as f:
        coord = dict(tomllib.load(f)["coordination"])
    if cycle_s is not None:
        rtt = round(2 * (cycle_s + airtime_s + 0.2) + 0.1, 2)
        for k, v in (("tau_max_s", rtt), ("handshake_timeout_s", rtt),
                     ("handshake_margin_s", cycle_s)):
            if k in coord:
                coord[k] = v
    return [f"coordination.{k}={v}" for k, v in coord.items()]


def run_acoustic(spec: tuple) -> dict:
    """(key, scenario path, seed, overrides) -> the run's metrics and acoustic block."""
    key, path, seed, overrides = spec
    m = simulate_metrics(path, seed, overrides)
    a = m["acoustic"]
    return {"key": list(key), "seed": seed, **{k: m[k] for k in RUN_KEYS},
            **{k: a[k] for k in AC_KEYS}, **{f"lost_{k}": a["losses"][k] for k in LOSSES}}


def scenarios(tmp: Path) -> dict:
    """{name: (path, n_vehicles)}: the paper's and the gentle 5-chain."""
    return {"paper": (SCENARIO, 3), "chain5": (fleet_file(tmp, 5, "chain", gentle=True), 5)}


def cycle_s(medium: str, n: int) -> float | None:
    slot = MEDIA[medium][2]
    return None if slot is None else n * slot


def first_specs(scns, media, estimators, seeds, base) -> list[tuple]:
    """Event-triggered (every estimator), every slot and the delay protocols."""
    from runtime.config_acoustic import AcousticCfg
    out = []
    for sc, (path, n) in scns.items():
        for md in media:
            ov = [*base, *medium_overrides(md)]
            for e in estimators:
                out += [((sc, md, "event", e, ""), path, s, [*ov, f"coordination.estimator={e}"])
                        for s in seeds]
            out += [((sc, md, "every_slot", estimators[0], ""), path, s,
                     [*ov, "coordination.mode=periodic", "coordination.periodic_rate_hz=10",
                      f"coordination.estimator={estimators[0]}"]) for s in seeds]
            if sc != "paper" or md not in DELAY_MEDIA:
                continue
            air = AcousticCfg(modem=MEDIA[md][0]).profile().airtime_s(COMPACT_SIZE)
            for p in PROTOCOLS:
                variants = [("paper", None)] + ([] if p == "naive" else
                                                [("tdma", cycle_s(md, n))])
                for case, cyc in variants:
                    out += [((sc, md, f"delay_{p}", "anchor", case), path, s,
                             [*ov, *protocol_overrides(p, cyc, air)]) for s in seeds]
    return out


def periodic_specs(budgets: dict, scns, estimator, seeds, base, hz, n_ticks) -> tuple:
    """One periodic run per (scenario, medium) at the fleet's frame budget; also the
    rates {(scenario, medium): periodic_rate_hz}. Under TDMA the period is at least one
    cycle: a shorter one sends no more frames, its broadcasts only replace each other."""
    out, rates = [], {}
    for (sc, md), b in budgets.items():
        path, n = scns[sc]
        cyc = cycle_s(md, n)
        k_min = 1 if cyc is None else math.ceil(round(cyc * hz, 6))
        rates[sc, md] = hz / max(k_min, period_ticks(b, n, n_ticks[sc]))
        out += [((sc, md, "periodic", estimator, ""), path, s,
                 [*base, *medium_overrides(md), "coordination.mode=periodic",
                  f"coordination.periodic_rate_hz={rates[sc, md]!r}",
                  f"coordination.estimator={estimator}"]) for s in seeds]
    return out, rates


def mean_rows(runs, budgets: dict, rates: dict) -> list[dict]:
    groups: dict = {}
    for r in runs:
        groups.setdefault(tuple(r["key"]), []).append(r)
    rows = []
    for (sc, md, scheme, est, case), rs in groups.items():
        modem, mac, slot, _ = MEDIA[md]
        row = {"scenario": sc, "medium": md, "modem": modem, "mac": mac,
               "slot_s": "" if slot is None else slot, "scheme": scheme, "estimator": est,
               "case": case, "seeds": len(rs), "periodic_rate_hz": "", "budget_frames": ""}
        if scheme == "periodic":
            row["periodic_rate_hz"], row["budget_frames"] = rates[sc, md], budgets[sc, md]
        elif scheme == "every_slot":
            row["periodic_rate_hz"] = 10.0
        for k in (*RUN_KEYS, *AC_KEYS, *(f"lost_{x}" for x in LOSSES)):
            row[k] = sum(r[k] for r in rs) / len(rs)
        rows.append(row)
    return rows


# ---- the range at which frames fail ---------------------------------------------------

def link_model(modem_name: str):
    """The medium of the example's ambient on ``modem_name``: (snr_db(range_m), fer(snr_db))."""
    from comms import acoustic_physics as phys
    from comms.acoustic_medium import AcousticMedium
    from comms.build import acoustic_settings
    from runtime.config_acoustic import AcousticCfg
    cfg = AcousticCfg(modem=modem_name, mac="aloha", **ambient())
    medium = AcousticMedium({1: ()}, (1,), {}, acoustic_settings(cfg, (1,)))
    m = cfg.profile()

    def snr_db(r):
        return phys.received_level_db(m.source_level_db, r, m.carrier_khz,
                                      cfg.spreading_k) - medium.noise_db
    return snr_db, medium.frame_error


def range_rows(modems) -> list[dict]:
    rows = []
    for name in modems:
        snr, fer = link_model(name)
        rows += [{"scenario": "-", "medium": "-", "modem": name, "scheme": "range",
                  "range_m": r, "snr_db": snr(r), "fer": fer(snr(r))} for r in RANGES_M]
    return rows


def fer_crossing(modem_name: str, p: float) -> float:
    """The range [m] at which the frame error probability reaches ``p`` (bisection on
    log range; FER grows with range)."""
    snr, fer = link_model(modem_name)
    lo, hi = 0.0, 7.0          # log10 of 1 m .. 10 000 km
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if fer(snr(10 ** mid)) < p else (lo, mid)
    return 10 ** hi


# ---- tables ------------------------------------------------------------------------

def _f(v, fmt="{:.2f}"):
    return "" if v == "" or v is None else fmt.format(v)


def tables(rows, estimators, modems) -> str:
    by = {(r["scenario"], r["medium"], r["scheme"], r["estimator"], r["case"]): r
          for r in rows if r["scheme"] != "range"}
    lines = ["### Coordination error xi_final [m] / frames sent by the fleet", "",
             "| scenario | medium | frame [s] | "
             + " | ".join(f"event {e}" for e in estimators)
             + " | periodic at budget (rate) | every slot | airtime event/budget/slot [s] "
               "| energy event/budget/slot [kJ] |",
             "|---" * (6 + len(estimators)) + "|"]
    for sc, md in dict.fromkeys((k[0], k[1]) for k in by):
        ev = [by.get((sc, md, "event", e, "")) for e in estimators]
        per, slot = by.get((sc, md, "periodic", estimators[0], "")), \
            by.get((sc, md, "every_slot", estimators[0], ""))
        trio = [ev[0], per, slot]
        cells = [f"{r['coordination_error_final']:.2f} / {r['frames_sent']:.0f}" if r else ""
                 for r in (*ev, per, slot)]
        if per:
            cells[len(estimators)] += f" ({per['periodic_rate_hz']:.3g} Hz)"
        lines.append(f"| {sc} | {md} | {ev[0]['frame_airtime_s']:.2f} | " + " | ".join(cells)
                     + " | " + " / ".join(_f(r and r["airtime_s"], "{:.0f}") for r in trio)
                     + " | " + " / ".join(_f(r and r["energy_j"] / 1e3) for r in trio) + " |")
    delay = [r for r in rows if r["scheme"].startswith("delay_")]
    if delay:
        lines += ["", "### Sec. 4.3 delay protocols (paper scenario, anchor)", "",
                  "| medium | protocol | timings | frames | xi_final [m] | formation rms [m] "
                  "| desync max [m] | desync p99 [m] |", "|---|---|---|---|---|---|---|---|"]
        for r in delay:
            lines.append(f"| {r['medium']} | {r['scheme'][6:]} | {r['case']} "
                         f"| {r['frames_sent']:.0f} | {r['coordination_error_final']:.2f} "
                         f"| {r['formation_error_rms_m']:.2f} | {r['estimator_desync_max']:.2f} "
                         f"| {r['estimator_desync_p99']:.2f} |")
    lines += ["", "### Range at which 18-byte frames fail (example ambient)", "",
              "| modem | FER 1 % at [m] | FER 50 % at [m] |", "|---|---|---|"]
    lines += [f"| {m} | {fer_crossing(m, 0.01):.0f} | {fer_crossing(m, 0.5):.0f} |"
              for m in modems]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help=f"a tiny grid: 60 s runs, the first estimator, {', '.join(QUICK_MEDIA)}")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS),
                    help="comma-separated subset of %(default)s; the first sets the budgets")
    add_study_arguments(ap, Path("acoustic-study.png"))
    args = ap.parse_args(argv)
    estimators = args.estimators.split(",")
    if args.quick:
        estimators, args.duration = estimators[:1], args.duration or 60.0
    bad = [e for e in estimators if e not in ESTIMATORS]
    if bad:
        ap.error(f"--estimators: unknown {bad}; allowed: {', '.join(ESTIMATORS)}")
    if not 1 <= args.jobs <= 64:
        ap.error(f"--jobs {args.jobs}: expected 1..64")
    if args.duration is not None and not 0 < args.duration <= 1e5:   # NaN fails too
        ap.error(f"--duration {args.duration}: expected 0 < s <= 100000")
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated integers, e.g. 1,2")
    if not args.out.parent.is_dir():
        ap.error(f"--out {args.out}: the folder {args.out.parent} does not exist")
    media = QUICK_MEDIA if args.quick else tuple(MEDIA)
    base = [f"run.duration_s={args.duration!r}"] if args.duration else []
    from runtime.config import load_scenario
    from runtime.config_acoustic import MODEMS
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="acoustic-study-") as tmp:
        scns = scenarios(Path(tmp))
        loaded = {sc: load_scenario(p, base).scenario for sc, (p, _) in scns.items()}
        n_ticks = {sc: s.run_ticks() for sc, s in loaded.items()}
        hz = loaded["paper"].run.control_rate_hz
        runs = run_all(first_specs(scns, media, estimators, seeds, base), args.jobs,
                       run_acoustic)
        budgets = {}
        for r in runs:
            sc, md, scheme, est, _ = r["key"]
            if scheme == "event" and est == estimators[0]:
                budgets[sc, md] = budgets.get((sc, md), 0) + r["frames_sent"] / len(seeds)
        todo, rates = periodic_specs(budgets, scns, estimators[0], seeds, base, hz, n_ticks)
        runs += run_all(todo, args.jobs, run_acoustic)
    rows = mean_rows(runs, budgets, rates)
    rows += range_rows(MODEMS)
    from tools.acoustic_study_plot import plot
    dur = ", ".join(f"{sc} {s.run.duration_s:g} s" for sc, s in loaded.items())
    plot(rows, args.out, f"CPF over the acoustic medium: coordination against airtime, "
                         f"energy and range ({dur}, seeds {args.seeds})")
    if args.csv:
        write_csv(rows, args.csv, FIELDS)
    print(tables(rows, estimators, MODEMS))
    cmd = " ".join(["python tools/acoustic_study.py", *(argv if argv is not None
                                                        else sys.argv[1:])])
    print(f"\n{len(runs)} in-process runs, {time.perf_counter() - t0:.0f} s wall, "
          f"{args.jobs} jobs: {cmd}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The epsilon trade-off of Sec. 4.2: messages against coordination error over epsilon^2.

    python tools/epsilon_tradeoff.py --jobs 2       # ~60 in-process runs, a few minutes
    python tools/epsilon_tradeoff.py --eps2 0.5,4 --estimators anchor,per_link \\
        --duration 60 --out /tmp/eps.png --csv /tmp/eps.csv

A vehicle broadcasts when |gamma_i - gamma_hat_i| >= epsilon^2 (Sec. 4.2): the smaller
epsilon^2, the tighter the coordination and the more messages. On the paper's scenario
(configs/paper/strategy2-event.toml, in process, as ``cpf run --mode inprocess``) this
runs, for every estimator option (``coordination.estimator``) and every epsilon^2 of
the grid, the event-triggered fleet, and reports its messages (``broadcasts_total``),
``coordination_error_final`` and ``formation_error_final_m``, the mean over the seeds.

Baselines, at the same estimators as the first one listed (the default ``anchor``):
- time-triggered (``mode = "periodic"``: every vehicle broadcasts every k control
  ticks, eq. (15) on the same estimators in between), one run per epsilon^2, with k
  chosen so the fleet's total broadcasts match that epsilon^2's event-triggered budget
  (rate = messages / (n_vehicles duration), rounded to a divisor 10/k Hz of the
  control rate, which the config requires);
- periodic at 10 Hz (every control tick) and continuous communication (eq. 13), as
  references.
Writes one PNG (x messages, y coordination error, both log) and a CSV of every point.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot.core.coordinator import ESTIMATORS  # noqa: E402
from tools.estimator_table import PAPER, run_all  # noqa: E402

SCENARIO = PAPER / "strategy2-event.toml"
EPS2 = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0, 8.0)   # [m], log-spaced
FIELDS = ("scheme", "estimator", "eps2_m", "periodic_rate_hz", "budget", "seeds",
          "broadcasts_total", "coordination_error_final", "formation_error_final_m")
METRICS = FIELDS[-3:]
LABEL_OFFSETS = ((3, 5), (5, -10), (-13, 4), (5, -10), (-12, -11))   # [points]


def period_ticks(budget: float, n_vehicles: int, n_ticks: int) -> int:
    """The k (broadcast every k control ticks) whose fleet total is nearest ``budget``.
    A periodic vehicle sends on ticks k, 2k, ... before the run's last tick, so
    floor((n_ticks - 1) / k) times (measured; tests/test_epsilon_tradeoff.py)."""
    return min(range(1, n_ticks + 1),
               key=lambda k: (abs(n_vehicles * ((n_ticks - 1) // k) - budget), k))


def event_specs(estimators, eps2, seeds, base, scenario=SCENARIO) -> list[tuple]:
    """Every event-triggered run, plus the 10 Hz periodic and continuous references."""
    out = [(("continuous", "-", ""), scenario, s,
            [*base, "coordination.mode=continuous"]) for s in seeds]
    out += [(("periodic", estimators[0], "10 Hz"), scenario, s,
             [*base, "coordination.mode=periodic", "coordination.periodic_rate_hz=10",
              f"coordination.estimator={estimators[0]}"]) for s in seeds]
    for e in estimators:
        for eps in eps2:
            out += [(("event", e, eps), scenario, s,
                     [*base, f"coordination.estimator={e}", f"coordination.epsilon2_m={eps}"])
                    for s in seeds]
    return out


def periodic_specs(rates: dict, estimator, seeds, base, scenario=SCENARIO) -> list[tuple]:
    """One periodic run per epsilon^2 at its rate {eps2: periodic_rate_hz}."""
    out = []
    for eps, rate in rates.items():
        out += [(("periodic", estimator, eps), scenario, s,
                 [*base, "coordination.mode=periodic", f"coordination.periodic_rate_hz={rate!r}",
                  f"coordination.estimator={estimator}"]) for s in seeds]
    return out


def mean_rows(runs, budgets: dict, rates: dict) -> list[dict]:
    """One row per (scheme, estimator, case), the metrics averaged over its seeds."""
    groups: dict = {}
    for r in runs:
        groups.setdefault(tuple(r["key"]), []).append(r)
    rows = []
    for (scheme, est, case), rs in groups.items():
        row = {"scheme": scheme, "estimator": est, "seeds": len(rs),
               "eps2_m": case if isinstance(case, float) else "",
               "periodic_rate_hz": "", "budget": ""}
        if scheme == "periodic":
            row["periodic_rate_hz"] = rates.get(case, 10.0)
            row["budget"] = budgets.get(case, "")
        for k in METRICS:
            row[k] = sum(r[k] for r in rs) / len(rs)
        rows.append(row)
    return rows


def write_csv(rows, path: Path, fields=FIELDS) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fields)
        w.writeheader()
        w.writerows(rows)


def plot(rows, out: Path, title: str) -> None:
    from matplotlib import colormaps
    from matplotlib.ticker import FuncFormatter

    from sil.figures.plots import _new_fig, _save
    fig = _new_fig((9.0, 6.2))
    ax = fig.add_subplot()
    cmap = colormaps["tab10"]
    event = [r for r in rows if r["scheme"] == "event"]
    ests = list(dict.fromkeys(r["estimator"] for r in event))
    for i, e in enumerate(ests):
        pts = sorted((r for r in event if r["estimator"] == e), key=lambda r: r["eps2_m"])
        x = [r["broadcasts_total"] for r in pts]
        y = [r["coordination_error_final"] for r in pts]
        ax.plot(x, y, "o-", color=cmap(i), ms=5, lw=1.4, label=f"event-triggered, {e}")
        off = LABEL_OFFSETS[i % len(LABEL_OFFSETS)]   # each line's labels on its own side
        for xi, yi, r in zip(x, y, pts):
            ax.annotate(f"{r['eps2_m']:g}", (xi, yi), textcoords="offset points",
                        xytext=off, fontsize=7, color=cmap(i))
    per = sorted((r for r in rows if r["scheme"] == "periodic" and r["eps2_m"] != ""),
                 key=lambda r: r["broadcasts_total"])
    if per:
        ax.plot([r["broadcasts_total"] for r in per],
                [r["coordination_error_final"] for r in per], "s--", color="0.25", ms=5,
                label=f"time-triggered (periodic), {per[0]['estimator']}, "
                      "at the event-triggered budgets")
    refs = {"periodic": dict(marker="D", ms=13, mfc="none", mec="tab:cyan", mew=1.8),
            "continuous": dict(marker="*", ms=9, color="black")}
    for r in rows:
        if r["scheme"] in refs and r["eps2_m"] == "":
            name = "periodic 10 Hz" if r["scheme"] == "periodic" else "continuous (eq. 13)"
            ax.plot([r["broadcasts_total"]], [r["coordination_error_final"]], ls="none",
                    label=f"{name}: {r['broadcasts_total']:.0f} msgs, "
                          f"{r['coordination_error_final']:.3f} m", **refs[r["scheme"]])
            if r["scheme"] == "continuous":
                ax.axhline(r["coordination_error_final"], color="black", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.tick_params(which="minor", labelsize=7)
    ax.set_xlabel("messages: gamma broadcasts of the whole fleet over the run [count]")
    ax.set_ylabel("coordination error at the end of the run, coordination_error_final [m]")
    ax.set_title(title, fontsize=11)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right",
              title="numbers by the points: $\\epsilon^2$ [m]", title_fontsize=8)
    _save(fig, out)


def add_study_arguments(ap, png: Path) -> None:
    """The arguments every study tool shares (this one, tools/acoustic_study.py)."""
    ap.add_argument("--seeds", default="1", help="comma-separated seeds, points are means")
    ap.add_argument("--duration", type=float, help="run.duration_s of every run [s]")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    ap.add_argument("--out", type=Path, default=png, help="the PNG")
    ap.add_argument("--csv", type=Path, help="also write every point here")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Event-triggered points are labelled by their epsilon^2 [m].")
    ap.add_argument("--eps2", default=",".join(f"{e:g}" for e in EPS2),
                    help="comma-separated epsilon^2 grid [m] (default %(default)s)")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS),
                    help="comma-separated subset of %(default)s; the first sets the "
                         "periodic baseline's budgets and estimators")
    ap.add_argument("--scenario", type=Path, default=SCENARIO,
                    help="an event-triggered scenario (default: the paper's, %(default)s); e.g. a "
                         "chain from tools/fleet.py, where no per-link block is exact")
    add_study_arguments(ap, Path("epsilon-tradeoff.png"))
    args = ap.parse_args(argv)
    try:
        eps2 = [float(e) for e in args.eps2.split(",")]
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError as exc:
        ap.error(f"--eps2 / --seeds: {exc}")
    estimators = args.estimators.split(",")
    bad = [e for e in estimators if e not in ESTIMATORS]
    if bad or args.jobs < 1 or min(eps2) <= 0 or (args.duration or 1) <= 0:
        ap.error(f"unknown estimators {bad}" if bad else
                 "--jobs must be >= 1, --eps2 and --duration > 0")
    from runtime.config import load_scenario
    base = [f"run.duration_s={args.duration!r}"] if args.duration else []
    from runtime.errors import ConfigError
    try:
        scn = load_scenario(args.scenario, base).scenario
    except ConfigError as exc:
        ap.error(str(exc))
    n, hz = len(scn.vehicles), scn.run.control_rate_hz
    # the planned ticks; a run until the path end may stop earlier (the periodic
    # baselines' rates then match the budgets only roughly)
    n_ticks = scn.run_ticks()
    t0 = time.perf_counter()
    runs = run_all(event_specs(estimators, eps2, seeds, base, args.scenario), args.jobs)
    budgets = {eps: sum(r["broadcasts_total"] for r in runs
                        if r["key"] == ["event", estimators[0], eps]) / len(seeds)
               for eps in eps2}
    rates = {eps: hz / period_ticks(b, n, n_ticks) for eps, b in budgets.items()}
    runs += run_all(periodic_specs(rates, estimators[0], seeds, base, args.scenario), args.jobs)
    rows = mean_rows(runs, budgets, rates)
    dur = f"{scn.run.duration_s:g} s" if not scn.until_path_end else \
        f"until the path end (at most {scn.max_duration_s():g} s)"
    seeds_text = f"seed{'s' if len(seeds) > 1 else ''} {args.seeds}"
    title = (f"Sec. 4.2 trade-off: smaller epsilon^2, more messages, tighter coordination\n"
             f"({scn.run.name}, Strategy {scn.outer_loop.strategy}, {n} vehicles, "
             f"{len(scn.topology.edges)} links, {dur}, {seeds_text})")
    plot(rows, args.out, title)
    if args.csv:
        write_csv(rows, args.csv)
    print(f"{'scheme':<10} {'estimator':<9} {'eps2':>5} {'rate_hz':>8} {'budget':>7} "
          f"{'msgs':>7} {'xi_final':>9} {'form_final':>10}")
    for r in rows:
        rate = f"{r['periodic_rate_hz']:.4g}" if r["periodic_rate_hz"] != "" else ""
        bud = f"{r['budget']:.0f}" if r["budget"] != "" else ""
        print(f"{r['scheme']:<10} {r['estimator']:<9} {r['eps2_m']!s:>5} {rate:>8} {bud:>7} "
              f"{r['broadcasts_total']:>7.0f} {r['coordination_error_final']:>9.3f} "
              f"{r['formation_error_final_m']:>10.3f}")
    print(f"{len(runs)} in-process runs, {time.perf_counter() - t0:.0f} s wall, wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

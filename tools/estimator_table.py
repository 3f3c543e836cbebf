"""The candidate table of the neighbour estimators (docs/coordination-estimators.md).

    python tools/estimator_table.py                 # every section, ~3-5 min on 2 busy cores
    python tools/estimator_table.py --sections paper --jobs 1

Every run is in process (sil.runner.inprocess.simulate, sil.results.outputs.analyse, as ``cpf run
--mode inprocess`` does); a row is one estimator (``coordination.estimator``):
- ``paper``: the paper's scenario (configs/paper/strategy2-event.toml) at epsilon^2 =
  1 and 4 m, seeds 1-3, with continuous communication's formation error
  (strategy2-continuous.toml) as the reference;
- ``delay``: the delay scenarios (strategy2-delay-{naive,handshake,taumax}.toml), with
  the estimator desync (largest |difference| of the two ends' copies of one estimate);
  ``fleet`` only where it may run (no delay protocol);
- ``fleets``: 5 and 8 vehicles, chain and ring (tools/fleet.py), with continuous
  communication as the reference. Their outer lanes (|d| up to 0.8 R) need far more
  than the top speed on the turns, so these runs measure mostly how the fleet
  recovers from saturation;
- ``gentle``: the 5-chain and the 8-ring with the turn radius 3 max|d| (the paper's
  outer-lane ratio, 4/3 of the centre lane's speed) and the run as long as the path:
  the estimators' own residual shows.
Cells are "mean (worst)" over the seeds: the worst is the largest value, except for
messages, where it is the mean alone. Prints Markdown; ``--json`` also writes the runs.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot.core.coordinator import ESTIMATORS  # noqa: E402

PAPER = ROOT / "configs" / "paper"
DELAYS = ("naive", "handshake", "taumax")
FLEETS = ((5, "chain"), (5, "ring"), (8, "chain"), (8, "ring"))
GENTLE = ((5, "chain"), (8, "ring"))
SECTIONS = ("paper", "delay", "fleets", "gentle")


def simulate_metrics(path: Path, seed: int, overrides) -> dict:
    """The numbers of metrics.json of one in-process run, as ``cpf run --mode inprocess``
    writes them (sil.results.outputs.analyse plus the runner's extra, e.g. ``acoustic``)."""
    from runtime.config import load_scenario
    from sil.runner.inprocess import simulate
    from sil.results.outputs import analyse

    loaded = load_scenario(path, [f"run.seed={seed}", *overrides])
    result = simulate(loaded)
    _, m = analyse(loaded, result.recorder, mode="inprocess",
                   wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
                   saturated_steps=result.saturated_steps, plant_steps=result.plant_steps)
    return {**m, **result.extra}


def run_one(spec: tuple) -> dict:
    """(key, scenario path, seed, overrides) -> the metrics of that in-process run."""
    key, path, seed, overrides = spec
    m = simulate_metrics(path, seed, overrides)
    keep = ("broadcasts_total", "coordination_error_final", "formation_error_final_m",
            "estimator_desync_max", "wall_time_s")
    return {"key": list(key), "seed": seed, **{k: m[k] for k in keep}}


def run_all(todo: list[tuple], jobs: int, fn=run_one) -> list[dict]:
    """``fn`` (default run_one) over ``todo`` in ``jobs`` processes (in order; one job: in
    this process)."""
    if jobs == 1:
        return [fn(s) for s in todo]
    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(fn, todo))


def specs(sections, estimators, seeds, fleet_seeds, tmp: Path) -> list[tuple]:
    out = []
    if "paper" in sections:
        for s in seeds:
            out.append((("paper", "continuous", 1.0), PAPER / "strategy2-continuous.toml", s, []))
            for eps in (1.0, 4.0):
                for e in estimators:
                    out.append((("paper", e, eps), PAPER / "strategy2-event.toml", s,
                                [f"coordination.estimator={e}", f"coordination.epsilon2_m={eps}"]))
    if "delay" in sections:
        for d in DELAYS:
            for e in estimators:
                if e == "fleet" and d != "naive":
                    continue            # the delay protocols need per-link blocks
                for s in seeds:
                    out.append((("delay", e, d), PAPER / f"strategy2-delay-{d}.toml", s,
                                [f"coordination.estimator={e}"]))
    for sec, fleets in (("fleets", FLEETS), ("gentle", GENTLE)):
        if sec not in sections:
            continue
        for n, topo in fleets:
            path = fleet_file(tmp, n, topo, gentle=sec == "gentle")
            for s in fleet_seeds:
                out.append(((sec, "continuous", f"{n}-{topo}"), path, s,
                            ["coordination.mode=continuous"]))
                for e in estimators:
                    out.append(((sec, e, f"{n}-{topo}"), path, s,
                                [f"coordination.estimator={e}"]))
    return out


def fleet_file(tmp: Path, n: int, topology: str, gentle: bool) -> Path:
    import tomli_w

    from tools.fleet import fleet_scenario
    if gentle:
        radius = 3 * 5.0 * (n - 1)            # lanes 10 m apart: max |d| = 5 (n - 1)
        data = fleet_scenario(n, topology, turn_radius_m=radius)
        length = 3 * 150.0 + 2 * math.pi * radius   # the paper's legs and two turns
        data["run"]["duration_s"] = round(length / 1.25 + 20.0)
    else:   # the length the table was made with (a fleet file runs until the path end)
        data = fleet_scenario(n, topology)
        data["run"]["duration_s"] = 520.0
    path = tmp / f"fleet{n}-{topology}{'-gentle' if gentle else ''}.toml"
    with path.open("wb") as f:
        tomli_w.dump(data, f)
    return path


def cell(values, worst=True, fmt="{:.3f}") -> str:
    mean = sum(values) / len(values)
    if not worst or len(values) == 1:
        return fmt.format(mean)
    return f"{fmt.format(mean)} ({fmt.format(max(values))})"


def messages(rs) -> str:
    return cell([r["broadcasts_total"] for r in rs], False, "{:.0f}")


def group(runs, section):
    """{(estimator, case): [runs]} of one section, in run order."""
    out: dict = {}
    for r in runs:
        sec, est, case = r["key"]
        if sec == section:
            out.setdefault((est, case), []).append(r)
    return out


def tables(runs, estimators) -> str:
    lines = []
    g = group(runs, "paper")
    if g:
        ref = {r["seed"]: r["formation_error_final_m"] for r in g.get(("continuous", 1.0), [])}
        lines += ["### Paper scenario (3 vehicles, star 1-2, 1-3), seeds "
                  f"{','.join(str(s) for s in sorted(ref))}", "",
                  "| estimator | eps^2 [m] | messages | coordination_error_final | "
                  "formation_error_final_m | formation - continuous [m] |",
                  "|---|---|---|---|---|---|"]
        for eps in (1.0, 4.0):
            for e in estimators:
                rs = g.get((e, eps))
                if not rs:
                    continue
                gap = [r["formation_error_final_m"] - ref[r["seed"]] for r in rs]
                lines.append(f"| {e} | {eps:g} | {messages(rs)} "
                             f"| {cell([r['coordination_error_final'] for r in rs])} "
                             f"| {cell([r['formation_error_final_m'] for r in rs])} "
                             f"| {cell(gap)} |")
        if ref:
            lines.append(f"| continuous | - | 10 Hz | - | {cell(list(ref.values()))} | 0 |")
        lines.append("")
    g = group(runs, "delay")
    if g:
        lines += ["### Delay scenarios (paper scenario, delays 0.5-2 s, eps^2 = 1 m)", "",
                  "| estimator | protocol | messages | coordination_error_final | "
                  "formation_error_final_m | estimator_desync_max [m] |",
                  "|---|---|---|---|---|---|"]
        for d in DELAYS:
            for e in estimators:
                rs = g.get((e, d))
                if not rs:
                    continue
                lines.append(f"| {e} | {d} | {messages(rs)} "
                             f"| {cell([r['coordination_error_final'] for r in rs])} "
                             f"| {cell([r['formation_error_final_m'] for r in rs])} "
                             f"| {cell([r['estimator_desync_max'] for r in rs])} |")
        lines.append("")
    for sec, fleets, title in (
            ("fleets", FLEETS, "Fleets (tools/fleet.py: turn radius 30 m, lanes 10 m apart "
                               "or less, up to 0.8 R), eps^2 = 1 m"),
            ("gentle", GENTLE, "Fleets with gentle turns (radius 3 max|d|: 60 m for 5, "
                               "105 m for 8), eps^2 = 1 m")):
        g = group(runs, sec)
        if not g:
            continue
        lines += [f"### {title}", "",
                  "| fleet | estimator | messages | coordination_error_final | "
                  "formation_error_final_m |", "|---|---|---|---|---|"]
        for n, topo in fleets:
            case = f"{n}-{topo}"
            for e in (*estimators, "continuous"):
                rs = g.get((e, case))
                if not rs:
                    continue
                msgs = "10 Hz" if e == "continuous" else messages(rs)
                lines.append(f"| {case} | {e} | {msgs} "
                             f"| {cell([r['coordination_error_final'] for r in rs])} "
                             f"| {cell([r['formation_error_final_m'] for r in rs])} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default=",".join(SECTIONS),
                    help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS),
                    help=f"comma-separated subset of {','.join(ESTIMATORS)}")
    ap.add_argument("--seeds", default="1,2,3", help="seeds of the paper and delay sections")
    ap.add_argument("--fleet-seeds", default="1", help="seeds of the fleets section")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    ap.add_argument("--json", type=Path, help="also write every run's numbers here")
    args = ap.parse_args(argv)
    sections = args.sections.split(",")
    estimators = args.estimators.split(",")
    bad = [s for s in sections if s not in SECTIONS] + [e for e in estimators
                                                         if e not in ESTIMATORS]
    if bad or args.jobs < 1:
        print(f"estimator_table: error: unknown {bad or '--jobs'}", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",")]
    fleet_seeds = [int(s) for s in args.fleet_seeds.split(",")]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="estimator-table-") as tmp:
        todo = specs(sections, estimators, seeds, fleet_seeds, Path(tmp))
        runs = run_all(todo, args.jobs)
    print(tables(runs, estimators))
    print(f"{len(runs)} in-process runs, {time.perf_counter() - t0:.0f} s wall, {args.jobs} "
          f"jobs: python tools/estimator_table.py --sections {','.join(sections)} "
          f"--estimators {','.join(estimators)} --seeds {args.seeds} "
          f"--fleet-seeds {args.fleet_seeds}")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

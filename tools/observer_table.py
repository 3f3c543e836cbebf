"""The observer (6) against the Kalman filter at several position-noise levels: a table.

    python tools/observer_table.py [--seeds 1,2,3] [--noise 0.1,0.3,1,3]
                                   [--variants eq6,kalman,eq6/estimate,kalman/estimate]
                                   [--scenario configs/paper/strategy2-event.toml]
                                   [--duration S] [--json FILE]

Each run is the scenario in process (sil.runner.inprocess.simulate, metrics by
sil.results.outputs.analyse, as ``cpf run --mode inprocess`` makes them) with
``noise.position_m`` = each level and ``observer.kind`` = each variant's observer; a
variant ``K/estimate`` also sets ``observer.control_position = "estimate"`` (the outer
loop's error e from the observer's position instead of the measured one). Prints a
markdown table, mean +- std over the seeds (sample std, ddof = 1), on stdout; progress
on stderr. docs/observers.md holds the table this made.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from runtime.config import load_scenario  # noqa: E402
from sil.runner.inprocess import simulate  # noqa: E402
from sil.results.outputs import analyse  # noqa: E402

SCENARIO = ROOT / "configs" / "paper" / "strategy2-event.toml"
COLUMNS = (("current_error_final_mps", "current error [m/s]", 4),
           ("pf_error_final_m", "PF error [m]", 3),
           ("formation_error_final_m", "formation error [m]", 3),
           ("broadcasts_total", "messages sent", 0),
           ("saturation_fraction", "thrusters saturated", 2))
VARIANTS = ("eq6", "kalman", "eq6/estimate", "kalman/estimate")


def variant_overrides(variant: str) -> list[str]:
    kind, _, position = variant.partition("/")
    if kind not in ("eq6", "kalman") or position not in ("", "estimate"):
        raise SystemExit(f"--variants: {variant!r} is not one of {', '.join(VARIANTS)}")
    out = [f"observer.kind={kind}"]
    if position:
        out.append("observer.control_position=estimate")
    return out


def run_once(scenario: Path, overrides: list[str]) -> dict:
    loaded = load_scenario(scenario, overrides)
    result = simulate(loaded)
    _, _, metrics = analyse(loaded, result.recorder.columns(), mode="inprocess",
                            wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
                            saturated_steps=result.saturated_steps,
                            plant_steps=result.plant_steps)
    return metrics


def cell(values: list[float], digits: int) -> str:
    mean = statistics.fmean(values)
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def table(results: dict, noise: list[float], variants: list[str]) -> str:
    head = ["σ_p [m]", "observer", "e from"] + [c[1] for c in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for n in noise:
        for var in variants:
            kind, _, position = var.partition("/")
            runs = results[n, var]
            cells = [cell([m[key] for m in runs], digits) for key, _, digits in COLUMNS]
            lines.append("| " + " | ".join([f"{n:g}", kind, position or "measured", *cells]) + " |")
    return "\n".join(lines)


def floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--noise", default="0.1,0.3,1,3", help="noise.position_m levels [m]")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--duration", type=float, default=None, help="run.duration_s [s]")
    ap.add_argument("--json", type=Path, default=None, help="also write every run's metrics")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    noise, variants = floats(args.noise), [v for v in args.variants.split(",") if v]
    extra = [] if args.duration is None else [f"run.duration_s={args.duration!r}"]
    results, t0 = {}, time.perf_counter()
    for n in noise:
        for var in variants:
            results[n, var] = []
            for seed in seeds:
                over = [f"run.seed={seed}", f"noise.position_m={n!r}", *variant_overrides(var),
                        *extra]
                results[n, var].append(run_once(args.scenario, over))
                print(f"σ_p {n:g} m, {var}, seed {seed}: done ({time.perf_counter() - t0:.0f} s)",
                      file=sys.stderr, flush=True)
    print(table(results, noise, variants))
    if args.json:
        args.json.write_text(json.dumps(
            [{"noise_position_m": n, "variant": var, "seed": s, **m}
             for (n, var), runs in results.items() for s, m in zip(seeds, runs)], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The observer without a water-speed sensor, measured: current error, path speed and
broadcasts of runs, as one markdown table (docs/observers.md, "Without a water-speed
sensor").

    python tools/surge_observer_table.py [--runs LABEL=RUN_DIR ...]
                                         [--inprocess] [--seeds 1,2,3] [--duration S]
                                         [--ground-speed-loop] [--scenario S] [--json FILE]

``--runs``: run directories made by ``cpf run`` (any mode: the real-time runs of the SIL
ArduPilot face are made with ``cpf run ... --mode realtime``, docs/stock-boats.md), each
labelled. ``--inprocess``: the scenario in process for each seed, with the scenario's
current and with none, our plant's observer on its measured surge ("measured") and on
the surge model ("model": observer.surge_input = "model", our plant standing in for a
boat without a water-speed sensor). ``--ground-speed-loop`` (with ``--inprocess``):
our plant's speed loop made to hold the speed over ground along the heading, as
ArduPilot Rover's does (an ideal one: its water-speed target is u_d - h'v_c with the
true current), by wrapping ``VehicleStep.references`` in this process only; the table
then also gives the error of the current across the heading, what such a boat's
commands need (docs/observers.md, assumption 1). In real time the SIL ArduPilot face
has that loop itself (``--set ardupilot.face_speed_loop=ground``): measure its runs with
``--runs``.

Columns, per run (mean over the vehicles):
- current error: ||v_hat_c - v_c||, "final" as metrics.json has it (the mean over the
  last 10 % of the run), and the mean over the straight legs from ``SETTLE_S`` on;
- path speed: the mean gamma_dot [m/s] on the straight legs of the centre path (gamma at
  least ``LEG_MARGIN_M`` from a turn) from ``SETTLE_S`` on, and its error against v_bar;
- broadcasts: gamma broadcasts in all (metrics.json broadcasts_total).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from runtime.config import load_scenario  # noqa: E402

SCENARIO = ROOT / "configs" / "paper" / "strategy2-event.toml"
SETTLE_S = 40.0          # the start (off the path, out of formation) left out
LEG_MARGIN_M = 10.0      # gamma this far from a turn counts as a straight leg


def straight(centre, gamma: np.ndarray) -> np.ndarray:
    """True where the centre path is straight at gamma and LEG_MARGIN_M either side."""
    out = np.ones(len(gamma), dtype=bool)
    for off in (-LEG_MARGIN_M, 0.0, LEG_MARGIN_M):
        g = np.clip(gamma + off, 0.0, centre.length)
        out &= np.array([centre.curvature(float(x)) == 0.0 for x in g])
    return out


@contextlib.contextmanager
def ground_speed_loop():
    """Within: our plant's speed target made a ground-speed one along the heading (this
    process; put back on leaving)."""
    import sil.vehicle.step as vehicle_step
    from runtime.signals import Setpoint
    from sil.vehicle.faces.ardupilot import water_speed_for   # the face's "ground" loop
    from sil.vehicle.faces.sil import SilFace
    water_loop, passive = vehicle_step.VehicleStep.references, SilFace.passive

    def references(self):
        sp, motors = water_loop(self)
        return Setpoint(sp.t_us, water_speed_for(sp.surge_mps, self.plant.state[2],
                                                 self.plant.current), sp.yaw_rate_rps), motors
    vehicle_step.VehicleStep.references = references
    SilFace.passive = False   # a passive face's control tick leaves references out
    try:
        yield
    finally:
        vehicle_step.VehicleStep.references, SilFace.passive = water_loop, passive


def measure(scenario, rows: np.ndarray, metrics: dict) -> dict:
    """The table's numbers of one run: its timeseries rows (a structured array with the
    columns of timeseries.csv) and its metrics.json."""
    centre = scenario.path.centre()
    vc = scenario.environment.current_mps
    speed = scenario.path.speed_mps
    cur_straight, path_speed, across_final = [], [], []
    t_final = 0.9 * float(rows["t_s"].max())
    for v in scenario.vehicles:
        s = rows[rows["vehicle"] == v.id]
        ex, ey = s["vc_hat_x_mps"] - vc[0], s["vc_hat_y_mps"] - vc[1]
        across = np.abs(-np.sin(s["psi_rad"]) * ex + np.cos(s["psi_rad"]) * ey)
        across_final.append(float(across[s["t_s"] >= t_final].mean()))
        keep = (s["t_s"] >= SETTLE_S) & straight(centre, s["gamma"])
        if not keep.any():
            continue
        cur_straight.append(float(np.hypot(ex, ey)[keep].mean()))
        path_speed.append(float(s["gamma_dot"][keep].mean()))
    ps = float(np.mean(path_speed)) if path_speed else float("nan")
    return {"current_error_final_mps": metrics["current_error_final_mps"],
            "current_across_error_final_mps": float(np.mean(across_final)),
            "pf_error_final_m": metrics["pf_error_final_m"],
            "current_error_straight_mps": float(np.mean(cur_straight)) if cur_straight else float("nan"),
            "path_speed_mps": ps, "path_speed_error": ps / speed - 1.0,
            "broadcasts_total": metrics["broadcasts_total"],
            "sim_time_s": metrics["sim_time_s"], "status": metrics.get("status", "")}


def read_run(run_dir: Path) -> dict:
    loaded = load_scenario(run_dir / "scenario.resolved.toml")
    rows = np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    out = measure(loaded.scenario, rows, metrics)
    sc = loaded.scenario
    out["water_speed"] = ("model" if sc.observer.surge_input == "model" else
                          sc.ardupilot.water_speed if any(v.profile == "ardupilot" for v in sc.vehicles)
                          else "measured")
    out["current_mps"] = list(sc.environment.current_mps)
    out["seed"] = sc.run.seed
    out["mode"] = metrics.get("mode", "")
    return out


def run_inprocess(scenario: Path, overrides: list[str]) -> dict:
    from sil.results.outputs import analyse
    from sil.runner.inprocess import simulate
    loaded = load_scenario(scenario, overrides)
    result = simulate(loaded)
    _, metrics = analyse(loaded, result.recorder, mode="inprocess",
                         wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
                         saturated_steps=result.saturated_steps, plant_steps=result.plant_steps)
    rows = result.recorder.columns()
    names = list(rows)
    arr = np.rec.fromarrays([np.asarray(rows[n], dtype=float) for n in names], names=names)
    out = measure(loaded.scenario, arr, metrics)
    out["current_mps"] = list(loaded.scenario.environment.current_mps)
    out["seed"] = loaded.scenario.run.seed
    out["mode"] = "inprocess"
    return out


KEYS = (("current_error_final_mps", 3), ("current_across_error_final_mps", 3),
        ("current_error_straight_mps", 3), ("path_speed_mps", 3), ("path_speed_error", 1),
        ("pf_error_final_m", 3), ("broadcasts_total", 0))


def cell(values: list[float], digits: int, percent: bool = False) -> str:
    """One value, or mean +- sample std over seeds."""
    scale = 100.0 if percent else 1.0
    vals = [scale * v for v in values]
    sign = "+" if percent else ""
    unit = " %" if percent else ""
    if len(vals) == 1:
        return f"{vals[0]:{sign}.{digits}f}{unit}"
    return f"{np.mean(vals):{sign}.{digits}f} ± {np.std(vals, ddof=1):.{digits}f}{unit}"


def fmt(rows: list[tuple[str, dict]], across: bool = False) -> str:
    """A markdown table; rows that differ only by seed are one row, mean +- std."""
    head = ["run", "water speed", "current [m/s]", "seeds", "t [s]", "current error final [m/s]",
            *(["across-heading error final [m/s]"] if across else []),
            "current error straight [m/s]", "path speed straight [m/s]", "vs v̄", "PF error final [m]",
            "broadcasts"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    groups: dict = {}
    for label, r in rows:
        key = (label, r["water_speed"], tuple(r["current_mps"]), round(r["sim_time_s"]))
        groups.setdefault(key, []).append(r)
    for (label, ws, current, t), runs in groups.items():
        cur = "none" if not any(current) else f"({current[0]:g}, {current[1]:g})"
        cells = {k: cell([r[k] for r in runs], d, k == "path_speed_error") for k, d in KEYS}
        lines.append("| " + " | ".join([
            label, ws, cur, ",".join(str(r["seed"]) for r in runs), str(t),
            cells["current_error_final_mps"],
            *([cells["current_across_error_final_mps"]] if across else []),
            cells["current_error_straight_mps"], cells["path_speed_mps"],
            cells["path_speed_error"], cells["pf_error_final_m"],
            cells["broadcasts_total"]]) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="*", default=[], metavar="LABEL=RUN_DIR")
    ap.add_argument("--inprocess", action="store_true")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--duration", type=float, default=150.0)
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--ground-speed-loop", action="store_true",
                    help="--inprocess: our plant holding the ground speed along its heading (Rover)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.ground_speed_loop:
        if not args.inprocess or args.runs:
            ap.error("--ground-speed-loop is for --inprocess runs only")
    rows: list[tuple[str, dict]] = []
    for spec in args.runs:
        label, sep, path = spec.partition("=")
        if not sep:
            ap.error(f"--runs {spec!r}: LABEL=RUN_DIR")
        rows.append((label, read_run(Path(path))))
    if args.inprocess:
        seeds = [int(s) for s in args.seeds.split(",") if s]
        base = load_scenario(args.scenario).scenario.environment.current_mps
        for current in (base, [0.0, 0.0]):
            for surge in ("measured", "model"):
                for seed in seeds:
                    t0 = time.perf_counter()
                    with ground_speed_loop() if args.ground_speed_loop \
                            else contextlib.nullcontext():
                        r = run_inprocess(args.scenario, [
                            f"run.seed={seed}", f"run.duration_s={args.duration}",
                            f"environment.current_mps=[{current[0]},{current[1]}]",
                            f"observer.surge_input={surge}"])
                    r["water_speed"] = surge
                    rows.append(("our plant" + (", ground-speed loop" if args.ground_speed_loop
                                                else "") + ", in process", r))
                    print(f"seed {seed} {surge} current {current}: {time.perf_counter() - t0:.1f} s",
                          file=sys.stderr)
    print(fmt(rows, across=args.ground_speed_loop))
    if args.json:
        args.json.write_text(json.dumps([{"label": k, **v} for k, v in rows], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

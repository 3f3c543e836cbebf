"""A sweep's summary: OUT/summary.csv (one row per run) and OUT/plots/ (box plots of the
main metrics across seeds, one box per setting).

Rows come from the run directories on disk (metrics.json, run.json), so a resumed
sweep's summary has the runs of every invocation; a run directory whose run.json names
another spec is not this sweep's run and is left out. Figures use completed runs only.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from sil.sweeps.plan import RUN_FILE, Plan, read_json

METRICS = ("formation_error_rms_m", "formation_error_final_m", "pf_error_final_m",
           "pf_distance_sum_rms_m", "coordination_error_final", "current_error_final_mps",
           "broadcasts_total", "saturation_fraction", "sim_time_s", "wall_time_s")
PLOTTED = METRICS[:8]          # the control and communication figures (not the times)
LABELS = {"formation_error_rms_m": "formation error, RMS [m]",
          "formation_error_final_m": "formation error, final [m]",
          "pf_error_final_m": "path-following error, final [m]",
          "pf_distance_sum_rms_m": "sum of distances to targets, RMS [m]",
          "coordination_error_final": "coordination error max|L gamma|, final [m]",
          "current_error_final_mps": "current estimate error, final [m/s]",
          "broadcasts_total": "broadcasts (fleet total)",
          "saturation_fraction": "fraction of plant steps saturated"}


def rows(out: Path, plan: Plan, outcomes: dict) -> list[dict]:
    """One dict per run that ran now or earlier (plan order)."""
    keys = [k for k, _ in plan.fixed] + plan.point_keys
    table = []
    for spec in plan.runs:
        run_dir = out / "runs" / spec.run_id
        record = read_json(run_dir / RUN_FILE)
        outcome = outcomes.get(spec.run_id)
        if record is not None and record.get("spec") != spec.spec():
            record = None                 # another sweep's run, about to be replaced
        if outcome is None and record is None:
            continue
        metrics = read_json(run_dir / "metrics.json") if record is not None else None
        values = dict(spec.fixed + spec.point)
        row = {"run_id": spec.run_id, **{k: values.get(k, "") for k in keys}, "seed": spec.seed}
        code = outcome.exit_code if outcome is not None else record.get("exit_code")
        if outcome is not None and outcome.error:         # timed out, task lost, ...
            status = f"failed: {outcome.error}"
        elif metrics is not None and "status" in metrics:  # completed, interrupted, failed: ...
            status = metrics["status"]
        else:
            status = f"failed: exit status {code}, no metrics.json (see logs/{spec.run_id}.log)"
        row.update(status=status, exit_code="" if code is None else code)
        for m in METRICS:
            value = (metrics or {}).get(m, "")
            row[m] = value if isinstance(value, (int, float)) else ""
        table.append(row)
    return table


def write_csv(path: Path, plan: Plan, table: list[dict]) -> None:
    keys = [k for k, _ in plan.fixed] + plan.point_keys
    columns = ["run_id", *keys, "seed", "status", "exit_code", *METRICS]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for row in table:
            writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})


def setting_labels(plan: Plan) -> dict[tuple, str]:
    """A short label per setting: the last part of each varying key when that is unique
    (``epsilon2_m=0.5``), the whole key otherwise; one line per key."""
    keys = plan.point_keys
    tails = [k.rsplit(".", 1)[-1] for k in keys]
    short = {k: (t if tails.count(t) == 1 else k) for k, t in zip(keys, tails)}
    return {p: ("\n".join(f"{short[k]}={v}" for k, v in p) if p else plan.scenario.stem)
            for p in plan.points}


def by_setting(plan: Plan, table: list[dict], metric: str) -> list[tuple[str, list[float]]]:
    labels = setting_labels(plan)
    values: dict[tuple, list[float]] = {p: [] for p in plan.points}
    point_of = {r.run_id: r.point for r in plan.runs}
    for row in table:
        v = row.get(metric)
        if row["status"] == "completed" and isinstance(v, (int, float)) and math.isfinite(v):
            values[point_of[row["run_id"]]].append(float(v))
    return [(labels[p], vs) for p, vs in values.items() if vs]


def plot_boxes(folder: Path, plan: Plan, table: list[dict]) -> list[Path]:
    """plots/<metric>.png for each plotted metric that has completed runs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    old = tuple(int(x) for x in matplotlib.__version__.split(".")[:2]) < (3, 10)
    horizontal = {"vert": False} if old else {"orientation": "horizontal"}
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for metric in PLOTTED:
        groups = by_setting(plan, table, metric)
        if not groups:
            continue
        names = [g[0] for g in groups]
        lines = max(n.count("\n") + 1 for n in names)
        height = max(2.8, 0.45 * len(groups) * max(1, lines * 0.8) + 1.6)
        width = 7.5 + 0.07 * max(len(line) for n in names for line in n.split("\n"))
        fig, ax = plt.subplots(figsize=(min(width, 13), min(height, 30)))
        data = [g[1] for g in groups]
        ax.boxplot(data, widths=0.55, showfliers=False, **horizontal,
                   medianprops={"color": "tab:red", "linewidth": 1.6})
        rng = np.random.default_rng(0)               # jitter only: not a result
        for k, vs in enumerate(data, start=1):
            ax.scatter(vs, k + rng.uniform(-0.15, 0.15, len(vs)), s=9, alpha=0.5,
                       color="tab:blue", zorder=3)
        ax.set_yticks(range(1, len(names) + 1), names)
        ax.invert_yaxis()                            # first setting on top
        ax.set_xlabel(LABELS.get(metric, metric))
        n = sorted({len(vs) for vs in data})
        runs = f"{n[0]}" if len(n) == 1 else f"{n[0]}-{n[-1]}"
        ax.set_title(f"{plan.scenario.stem} ({plan.mode}): {metric}\n"
                     f"{runs} completed seed(s) per setting; box = quartiles, "
                     "line = median, whiskers 1.5 IQR", fontsize=9)
        ax.grid(axis="x", alpha=0.3)
        fig.tight_layout()
        path = folder / f"{metric}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def digest(plan: Plan, table: list[dict]) -> str:
    """Medians per setting of three headline metrics, for the terminal."""
    heads = ("formation_error_rms_m", "pf_error_final_m", "broadcasts_total")
    cols = {m: dict(by_setting(plan, table, m)) for m in heads}
    labels = setting_labels(plan)
    lines = [f"  {'setting':34s} {'runs':>5s} " + " ".join(f"{m:>22s}" for m in heads)]
    for p in plan.points:
        name = labels[p].replace("\n", " ")
        done = cols[heads[0]].get(labels[p], [])
        med = [_median(cols[m].get(labels[p], [])) for m in heads]
        lines.append(f"  {name[:34]:34s} {len(done):5d} " + " ".join(
            f"{x:22.4g}" if x is not None else f"{'-':>22s}" for x in med))
    return "\n".join(lines)


def _median(vs: list[float]) -> float | None:
    if not vs:
        return None
    s = sorted(vs)
    mid = len(s) // 2
    return s[mid] if len(s) % 2 else 0.5 * (s[mid - 1] + s[mid])

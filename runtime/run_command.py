"""``cpf run``: load and validate, simulate in the chosen mode, write the run directory."""
from __future__ import annotations

import json
import sys

import tomli_w

from runtime.config import load_scenario
from runtime.errors import ConfigError


def scenario_overrides(args) -> list[str]:
    extra = list(args.overrides)
    if args.seed is not None:
        extra.append(f"run.seed={args.seed}")
    if args.duration is not None:
        extra.append(f"run.duration_s={float(args.duration)!r}")
    return extra


def resolve_port_base(args, overrides: list[str]) -> list[str]:
    if args.port_base is None or args.mode == "inprocess":
        return overrides
    if args.port_base == "auto":
        from runtime.ports import free_port_base
        ids = [v.id for v in load_scenario(args.scenario, overrides).scenario.vehicles]
        return overrides + [f"endpoints.base_port={free_port_base(ids)}"]
    if not args.port_base.isdigit():
        raise ConfigError(f"--port-base {args.port_base!r}: expected a port number or 'auto'")
    return overrides + [f"endpoints.base_port={args.port_base}"]


def simulate(loaded, mode: str, tmp, show: bool):
    """Run in ``mode``; returns a SimResult. The progress bar is for in-process runs."""
    if mode != "inprocess":
        from sil.multiprocess import simulate_processes
        scenario_file = tmp / "scenario.resolved.toml"
        return simulate_processes(loaded, mode, tmp, scenario_file)
    from sil.inprocess import simulate as simulate_inprocess
    if not show:
        return simulate_inprocess(loaded)
    from tqdm import tqdm
    n = round(loaded.scenario.run.duration_s * loaded.scenario.run.control_rate_hz)
    with tqdm(total=n, unit="tick", desc=loaded.scenario.run.name, leave=False) as bar:
        return simulate_inprocess(loaded, lambda k: bar.update(k - bar.n))


def run_command(args) -> int:
    from sil.metrics import estimator_desync
    from sil.outputs import analyse, default_out_dir, staged_dir, write_run

    loaded = load_scenario(args.scenario, resolve_port_base(args, scenario_overrides(args)))
    loaded.scenario.check_mode(args.mode)
    out = args.out if args.out is not None else default_out_dir(loaded)
    show = not args.quiet and sys.stderr.isatty()
    if show and args.mode != "inprocess":
        print(f"cpf: running {loaded.scenario.run.name} in {args.mode} mode "
              f"({1 + 2 * len(loaded.scenario.vehicles)} processes)...", file=sys.stderr)
    with staged_dir(out, args.overwrite) as tmp:
        with (tmp / "scenario.resolved.toml").open("wb") as f:
            tomli_w.dump(loaded.resolved_dict(), f)
        result = simulate(loaded, args.mode, tmp, show)
        v, derived, metrics = analyse(
            loaded, result.recorder.columns(), mode=args.mode,
            wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
            saturated_steps=result.saturated_steps, plant_steps=result.plant_steps)
        metrics.update(result.message_counts)
        metrics.update(estimator_desync(result.recorder.estimates))
        result.recorder.write_estimates_csv(tmp / "estimates.csv")
        metrics.update(result.extra)
        if result.channel is not None:
            with (tmp / "router.jsonl").open("w") as f:
                for rec in result.channel.sorted_ledger():
                    f.write(json.dumps(rec.as_dict()) + "\n")
        write_run(tmp, loaded, result.recorder, metrics, v, derived, plots=not args.no_plots)
        if not args.no_plots:
            from sil.plot_links import plot_links
            ledger = [json.loads(line) for line in (tmp / "router.jsonl").read_text().splitlines()]
            plot_links(tmp / "plots" / "links.png", ledger, f"{loaded.scenario.run.name}: link events")
    if not args.quiet:
        print(summary(out, metrics))
    return 0


def summary(out, m) -> str:
    keys = ("formation_error_rms_m", "formation_error_final_m", "pf_error_final_m",
            "pf_distance_sum_rms_m", "coordination_error_final", "current_error_final_mps",
            "broadcasts_total", "saturation_fraction", "realtime_factor")
    lines = [f"run directory: {out}"]
    lines += [f"  {k:28s} {m[k]:.4g}" if isinstance(m[k], float) else f"  {k:28s} {m[k]}"
              for k in keys]
    return "\n".join(lines)

"""Benchmarks measured side by side in one run (machines here are shared and noisy).

    python tools/bench.py [--repeat 3] [--duration 520] [--modes bare,inprocess,lockstep]
                          [--realtime-s 20] [--fleet 3,8,16,32,64] [--topology chain]
                          [--sweep-runs N --sweep-jobs 1,2 [--sweep-png FILE]] [--json FILE]

1. ``bare``: three vehicles, only the plant's RK4 at the plant rate and a trivial
   control law (proportional surge force, zero torque): the floor for any
   simulator of this model in Python.
2. ``inprocess``: the paper scenario (configs/paper/strategy2-event.toml) in one
   process: plants with inner loop and noise, autopilots, coordination, recording.
3. ``lockstep``: the same scenario as 7 processes (router, 3 plants, 3 autopilots)
   over Zenoh and MAVLink; also reports CPU per tick of each process and where
   the autopilots' wall time went (waiting for the router, for the plant, own work).
4. ``realtime`` (only with --realtime-s S > 0): an S-second run on the wall clock;
   reports pace (wall / sim of the plants' loops), deadline misses, jitter p99.
5. ``--fleet 3,8,...``: the chosen modes (bare, inprocess, lockstep) for fleets of each
   size made by tools/fleet.py (``fleet_scenario(n, --topology)``, written to a temp
   TOML); reports speed and the per-vehicle cost in vehicle-sim-seconds per wall second
   (n x sim / wall: flat in n means the cost per vehicle does not grow with the fleet);
   lockstep also its start-up (until every process is ready) and CPU per tick per role;
   with ``--realtime-s S`` a real-time run of S s per fleet size (deadline misses, jitter).
6. ``--sweep-runs N --sweep-jobs 1,2``: sweep throughput. One ``cpf run`` subprocess of
   the paper scenario (in-process, as a sweep runs it) gives one run's wall time t1; then
   ``cpf sweep --seeds 1-N --jobs J`` for each J (wall T_J, summary and plots included):
   runs per minute 60 N / T_J and parallel efficiency N t1 / (J T_J). ``--sweep-png``
   draws runs/min against jobs with the ideal line 60 J / t1.
Speeds are simulated seconds per wall second; the best of ``--repeat`` is kept.
``--modes none`` measures none of 1-3 (e.g. for a sweep-throughput run alone).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))   # fleet.py

import tomli_w  # noqa: E402

from runtime.config import load_scenario  # noqa: E402
from runtime.ports import free_port_base  # noqa: E402
from sil.dynamics.model import rk4_step  # noqa: E402
from sil.runner.inprocess import simulate  # noqa: E402

SCENARIO = ROOT / "configs" / "paper" / "strategy2-event.toml"


def bare_loop(loaded) -> dict:
    scn = loaded.scenario
    dt = 1.0 / scn.run.plant_rate_hz
    # the planned ticks: a fixed duration's, or a run until the path end's cap
    steps = scn.run_ticks() * round(scn.run.plant_rate_hz / scn.run.control_rate_hz)
    current = tuple(scn.environment.current_mps)
    states = [(v.initial.x_m, v.initial.y_m, 0.0, 0.0, 0.0, 0.0) for v in scn.vehicles]
    params = [loaded.models[v.id] for v in scn.vehicles]
    t0 = time.perf_counter()
    for _ in range(steps):
        for k in range(len(states)):
            s = states[k]
            tau = (1500.0 * (1.25 - s[3]), 0.0)  # trivial control law
            states[k] = rk4_step(s, tau, current, params[k], dt)
    return {"wall_s": time.perf_counter() - t0, "sim_s": steps * dt}


def inprocess(loaded) -> dict:
    result = simulate(loaded)   # sim_s: the actual end (a run until the path end may stop early)
    return {"wall_s": result.wall_time_s, "sim_s": result.sim_time_s}


def processes(loaded, mode: str, overrides, scenario: Path = SCENARIO) -> dict:
    from sil.runner.multiprocess import simulate_processes
    ids = [v.id for v in loaded.scenario.vehicles]
    loaded = load_scenario(scenario, overrides + [f"endpoints.base_port={free_port_base(ids)}"])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with (tmp / "scenario.resolved.toml").open("wb") as f:
            tomli_w.dump(loaded.resolved_dict(), f)
        result = simulate_processes(loaded, mode, tmp, tmp / "scenario.resolved.toml")
    keep = ("loop_cpu_us_per_tick", "autopilot_time_split_s", "deadline_misses",
            "loop_jitter_p99_ms", "pace", "delivery_lateness_p99_ms", "start_up_s")
    return {"wall_s": result.wall_time_s, "sim_s": result.sim_time_s,
            **{k: result.extra[k] for k in keep if k in result.extra}}


def fleet_axis(sizes, modes, topology: str, overrides, repeat: int, realtime_s: float = 0.0) -> dict:
    """Speed and per-vehicle cost (vehicle-sim-s per wall s) of each mode per fleet size;
    lockstep also its start-up (until every process is ready) and mean CPU per tick of
    each role; with ``realtime_s`` > 0 a real-time run of that length per size too."""
    from fleet import fleet_scenario
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = Path(tmp) / f"fleet{n}.toml"
            with path.open("wb") as f:
                tomli_w.dump(fleet_scenario(n, topology), f)
            loaded = load_scenario(path, overrides)
            runners = {"bare": lambda: bare_loop(loaded), "inprocess": lambda: inprocess(loaded),
                       "lockstep": lambda: processes(loaded, "lockstep", overrides, path)}
            for mode in modes:
                r = best_of(runners[mode], repeat)
                sim_s = r["sim_s"]   # the actual end (a run until the path end may stop early)
                line = {"wall_s": r["wall_s"], "speed_x_realtime": sim_s / r["wall_s"],
                        "vehicle_s_per_s": n * sim_s / r["wall_s"]}
                text = ""
                if mode == "lockstep":
                    line["start_up_s"] = r["start_up_s"]
                    line["cpu_us_per_tick"] = _role_means(r["loop_cpu_us_per_tick"])
                    text = f"  start-up {r['start_up_s']:5.2f} s  CPU/tick [us] {line['cpu_us_per_tick']}"
                out.setdefault(mode, {})[n] = line
                print(f"fleet {n:3d} {mode:10s} {line['wall_s']:8.3f} s wall  "
                      f"{line['speed_x_realtime']:8.1f}x real time  "
                      f"{line['vehicle_s_per_s']:8.0f} vehicle-s/s{text}", flush=True)
            if realtime_s > 0:
                rt = [*overrides, f"run.duration_s={realtime_s!r}"]
                with Canary(Path(tmp) / f"canary{n}.json") as canary:
                    r = processes(load_scenario(path, rt), "realtime", rt, path)
                r["canary_stalls"] = canary.stalls
                out.setdefault("realtime", {})[n] = r
                print(f"fleet {n:3d} realtime   {realtime_s:g} s: start-up {r['start_up_s']:5.2f} s  "
                      f"pace {r['pace']:.4f}  deadline misses {r['deadline_misses']}  "
                      f"jitter p99 {r['loop_jitter_p99_ms']:.2f} ms  "
                      f"canary stalls > 10 ms: {canary.stalls}", flush=True)
    return out


class Canary:
    """A process outside the run that only sleeps to a 20 ms grid and counts how often
    it wakes more than 10 ms late: stalls it sees too (the host took the CPUs) are not
    the run's doing. Measured here: every burst of plant deadline misses in a 32-vehicle
    real-time run came with a canary stall at the same instant."""

    CODE = ("import json, sys, time\n"
            "t0 = time.monotonic(); k = 0; n = 0\n"
            "while time.monotonic() - t0 < 3600:   # ended by terminate()\n"
            "    k += 1; target = t0 + 0.02 * k; d = target - time.monotonic()\n"
            "    time.sleep(max(0.0, d)); n += time.monotonic() - target > 0.010\n"
            "    open(sys.argv[1], 'w').write(json.dumps(n)) if k % 25 == 0 else None\n")

    def __init__(self, out: Path):
        self.out, self.stalls = out, None

    def __enter__(self) -> "Canary":
        self.proc = subprocess.Popen([sys.executable, "-c", self.CODE, str(self.out)],
                                     stdin=subprocess.DEVNULL)
        return self

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        self.proc.wait(10)
        try:
            self.stalls = json.loads(self.out.read_text())
        except (OSError, ValueError):
            self.stalls = None


def _role_means(per_process: dict) -> dict:
    """Mean of the per-process values of each role (autopilot, plant, router)."""
    roles: dict[str, list[float]] = {}
    for name, v in per_process.items():
        roles.setdefault(name.split("-")[0], []).append(v)
    return {role: round(sum(v) / len(v), 1) for role, v in sorted(roles.items())}


def _cpf(*args) -> float:
    """Wall time of one ``cpf ...`` subprocess (cwd = the repository: its code runs)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cpf.cli", *args], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, timeout=3600)
    return time.perf_counter() - t0


def sweep_throughput(n_runs: int, jobs_list, overrides_args, repeat: int) -> dict:
    """One run's wall time (best of ``repeat`` cpf run subprocesses) and, per jobs value,
    the wall time of an n_runs-seed cpf sweep, its runs per minute and efficiency."""
    with tempfile.TemporaryDirectory() as tmp:
        t1 = min(_cpf("run", str(SCENARIO), "--mode", "inprocess", "--seed", "1", "--quiet",
                      "--no-plots", "--out", f"{tmp}/one-{k}", *overrides_args)
                 for k in range(repeat))
        print(f"one cpf run (subprocess, in-process mode): {t1:.2f} s wall", flush=True)
        out = {"runs": n_runs, "one_run_wall_s": t1, "jobs": {}}
        for jobs in jobs_list:
            wall = _cpf("sweep", str(SCENARIO), "--seeds", f"1-{n_runs}", "--jobs", str(jobs),
                        "--out", f"{tmp}/sweep-j{jobs}", "--quiet", *overrides_args)
            r = {"wall_s": wall, "runs_per_min": 60.0 * n_runs / wall,
                 "efficiency": n_runs * t1 / (jobs * wall)}
            out["jobs"][jobs] = r
            print(f"sweep {n_runs} runs, {jobs} jobs: {wall:7.1f} s wall  "
                  f"{r['runs_per_min']:6.1f} runs/min  efficiency {r['efficiency']:.2f}",
                  flush=True)
    return out


def plot_sweep(path: Path, sweep: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    jobs = sorted(sweep["jobs"])
    rate = [sweep["jobs"][j]["runs_per_min"] for j in jobs]
    ideal = [60.0 * j / sweep["one_run_wall_s"] for j in jobs]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(jobs, ideal, "--", color="grey", label="ideal: jobs x 60 / one run's wall time")
    ax.plot(jobs, rate, "o-", label=f"cpf sweep, {sweep['runs']} runs")
    for j, r in zip(jobs, rate):
        ax.annotate(f"eff. {sweep['jobs'][j]['efficiency']:.2f}", (j, r),
                    textcoords="offset points", xytext=(6, -12), fontsize=8)
    ax.set_xticks(jobs)
    ax.set_xlabel("jobs (cores used)")
    ax.set_ylabel("runs per minute")
    ax.set_title("sweep throughput, paper scenario (in-process runs)", fontsize=10)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ints(text: str, what: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"bench: {what} {text!r}: expected whole numbers, e.g. 1,2") from None
    if not values or min(values) < 1:
        raise SystemExit(f"bench: {what} {text!r}: expected numbers >= 1")
    return values


def best_of(fn, repeat: int) -> dict:
    runs = [fn() for _ in range(repeat)]
    return min(runs, key=lambda r: r["wall_s"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="override run.duration_s")
    ap.add_argument("--modes", default="bare,inprocess,lockstep",
                    help="comma-separated bare, inprocess, lockstep, or none")
    ap.add_argument("--realtime-s", type=float, default=0.0, help="also run real time for S s")
    ap.add_argument("--fleet", default=None, metavar="N,N,...",
                    help="also measure the modes for fleets of these sizes (tools/fleet.py)")
    ap.add_argument("--topology", default="chain", help="fleet topology (chain, ring, star)")
    ap.add_argument("--sweep-runs", type=int, default=0, metavar="N",
                    help="also measure an N-run seed sweep's throughput")
    ap.add_argument("--sweep-jobs", default="1,2", metavar="J,J,...",
                    help="jobs values of the sweep throughput (default 1,2)")
    ap.add_argument("--sweep-png", type=Path, default=None, help="runs/min vs jobs figure")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    modes = [] if args.modes in ("none", "") else args.modes.split(",")
    unknown = set(modes) - {"bare", "inprocess", "lockstep"}
    if unknown:
        ap.error(f"--modes: unknown {', '.join(sorted(unknown))} (bare, inprocess, lockstep, none)")
    overrides = [] if args.duration is None else [f"run.duration_s={args.duration!r}"]
    loaded = load_scenario(SCENARIO, overrides)
    runners = {"bare": lambda: bare_loop(loaded), "inprocess": lambda: inprocess(loaded),
               "lockstep": lambda: processes(loaded, "lockstep", overrides)}
    results = {}
    for name in modes:
        r = best_of(runners[name], args.repeat)
        r["speed_x_realtime"] = r["sim_s"] / r["wall_s"]
        results[name] = r
        print(f"{name:10s} {r['wall_s']:8.3f} s wall  {r['speed_x_realtime']:8.0f}x real time")
    if "bare" in results and "inprocess" in results:
        ratio = results["inprocess"]["speed_x_realtime"] / results["bare"]["speed_x_realtime"]
        results["inprocess_over_bare"] = ratio
        print(f"inprocess / bare     = {ratio:.2f} (goal >= 0.5)")
    if "lockstep" in results and "inprocess" in results:
        ratio = results["lockstep"]["speed_x_realtime"] / results["inprocess"]["speed_x_realtime"]
        results["lockstep_over_inprocess"] = ratio
        print(f"lockstep / inprocess = {ratio:.2f} (goal >= 0.4); lockstep goal >= 200x")
    if "lockstep" in results:
        print("lockstep CPU per tick [us]:", results["lockstep"]["loop_cpu_us_per_tick"])
        print("autopilot wall split [s]:", results["lockstep"]["autopilot_time_split_s"])
    if args.realtime_s > 0 and not args.fleet:
        rt_over = [f"run.duration_s={args.realtime_s!r}"]
        r = processes(load_scenario(SCENARIO, rt_over), "realtime", rt_over)
        results["realtime"] = r
        print(f"realtime {args.realtime_s:g} s: pace {r['pace']:.4f} (goal <= 1.03), "
              f"deadline misses {r['deadline_misses']}, jitter p99 {r['loop_jitter_p99_ms']:.2f} ms "
              f"(goal < 5), router lateness p99 {r['delivery_lateness_p99_ms']:.2f} ms")
    if args.fleet:
        results["fleet"] = fleet_axis(_ints(args.fleet, "--fleet"), modes or ["inprocess"],
                                      args.topology, overrides, args.repeat, args.realtime_s)
    if args.sweep_runs > 0:
        extra = [] if args.duration is None else ["--duration", repr(args.duration)]
        sweep = sweep_throughput(args.sweep_runs, _ints(args.sweep_jobs, "--sweep-jobs"),
                                 extra, args.repeat)
        results["sweep"] = sweep
        if args.sweep_png:
            plot_sweep(args.sweep_png, sweep)
            print(f"sweep figure: {args.sweep_png}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

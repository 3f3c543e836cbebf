"""Lockstep and real-time runs: the harness starts the processes, then merges what
they wrote (raw per-tick rows, counters, the router's ledger) into the same
``SimResult`` an in-process run gives, so metrics, files and plots are shared.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path


from comms.zenoh_auth import credentials_dir
from runtime.config import LoadedScenario
from runtime.node_io import read_rows
from sil.harness import run_children
from sil.inprocess import SimResult
from sil.record import Recorder


def merge_rows(run_dir: Path, ids, dt_us: int) -> tuple[Recorder, dict]:
    """Join plant truth and autopilot telemetry on (tick, vehicle), in-process row order."""
    truth, telem, stats = {}, {}, {}
    for i in ids:
        t_rows, stats[f"plant-{i}"] = read_rows(run_dir, f"plant-{i}")
        a_rows, stats[f"autopilot-{i}"] = read_rows(run_dir, f"autopilot-{i}")
        truth[i] = {int(r[0]): tuple(r[1:].tolist()) for r in t_rows}
        telem[i] = {int(r[0]): tuple(r[1:].tolist()) for r in a_rows}
    ticks = sorted(set.intersection(*(set(truth[i]) & set(telem[i]) for i in ids)))
    est = {}
    for i in ids:
        rows, _ = read_rows(run_dir, f"estimates-{i}")
        for k, nb, own, other in rows.reshape(-1, 4).tolist():
            est.setdefault((int(k), i), []).append((int(nb), own, other))
    rec = Recorder()
    for k in ticks:
        t_s = k * dt_us * 1e-6
        for i in ids:
            tel = telem[i][k]
            rec.add(t_s, i, truth[i][k], tel[:-1] + (int(tel[-1]),))
            rec.add_estimates(t_s, i, est.get((k, i), []))
    return rec, stats


def simulate_processes(loaded: LoadedScenario, mode: str, run_dir: Path,
                       scenario_file: Path, progress=None) -> SimResult:
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    timeout = 120.0 + (2.0 if mode == "realtime" else 0.05) * scn.run.duration_s
    signing = scn.mavlink.signing
    credentials_dir(loaded, run_dir)   # throwaway Zenoh credentials, before any process starts
    run_children(scenario_file, run_dir, mode, ids, timeout,
                 throwaway_keys=signing.enabled and signing.generate, progress=progress)
    return collect(loaded, mode, run_dir, "completed")


def collect(loaded: LoadedScenario, mode: str, run_dir: Path, status: str) -> SimResult:
    """Merge what the processes wrote (all of it, or what they had when stopped: on
    SIGTERM every node writes its rows so far) into a SimResult."""
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    dt_us = round(1e6 / scn.run.control_rate_hz)
    try:
        return _collect(run_dir, mode, ids, dt_us, status)
    finally:
        for name in ("raw", "ready", "keys", "failsafe"):   # made by this run; keys are throwaway
            shutil.rmtree(run_dir / name, ignore_errors=True)
        (run_dir / "progress.json").unlink(missing_ok=True)


def _collect(run_dir: Path, mode: str, ids, dt_us: int, status: str) -> SimResult:
    rec, stats = merge_rows(run_dir, ids, dt_us)
    router = json.loads((run_dir / "raw" / "router.json").read_text())
    loops = [stats[f"{role}-{i}"]["loop"] or {} for role in ("plant", "autopilot") for i in ids]
    walls = [stats[f"autopilot-{i}"]["loop_wall_s"] for i in ids]
    extra = {
        "processes": 1 + 2 * len(ids),
        "deadline_misses": int(sum(l.get("deadline_misses", 0) for l in loops)),
        "loop_jitter_p99_ms": float(max((l.get("loop_jitter_p99_ms", 0.0) for l in loops),
                                        default=0.0)),
        "inbox_drops": _sum_counters(stats[f"autopilot-{i}"]["inbox_dropped"] for i in ids),
        "router_rejected": router["rejected"],
        "lost_vehicles": router.get("lost_vehicles", []),
    }
    if mode == "realtime" and status == "completed":
        plant_loops = [stats[f"plant-{i}"]["loop"] for i in ids]
        extra["pace"] = max(l["wall_s"] / l["sim_s"] for l in plant_loops)
        extra["delivery_lateness_p99_ms"] = router["delivery_lateness_p99_ms"]
    extra.update(vehicle_records(stats, ids))
    counts = {k: router[k] for k in ("messages_submitted", "messages_delivered",
                                     "messages_dropped", "messages_in_flight")}
    if mode == "lockstep" and status == "completed":
        # clock datagrams dropped as malformed / not a vehicle's READY / not for this vehicle
        extra["clock_rejected"] = _sum_counters(
            [router["clock_rejected"]] + [stats[f"autopilot-{i}"]["clock"]["rejected"] for i in ids])
        extra["autopilot_time_split_s"] = {
            i: {k: stats[f"autopilot-{i}"]["loop"][k]
                for k in ("release_s", "measurement_s", "compute_s", "wall_s")} for i in ids}
    if mode == "lockstep" and rec.rows:
        per_tick = {name: 1e6 * (st["loop"] or {}).get("loop_cpu_s", 0.0) / len(rec.rows) * len(ids)
                    for name, st in stats.items()}
        per_tick["router"] = 1e6 * (router.get("loop_cpu_s") or 0.0) / len(rec.rows) * len(ids)
        extra["loop_cpu_us_per_tick"] = {k: round(v, 1) for k, v in sorted(per_tick.items())}
    extra["cpu_s"] = {name: round(st["cpu"]["user_s"] + st["cpu"]["sys_s"], 3)
                      for name, st in sorted(stats.items())}
    extra["cpu_s"]["router"] = round(router["cpu"]["user_s"] + router["cpu"]["sys_s"], 3)
    return SimResult(rec, max((w or 0.0) for w in walls), len(rec.rows) / len(ids) * dt_us * 1e-6,
                     sum(stats[f"plant-{i}"]["steps"] for i in ids),
                     sum(stats[f"plant-{i}"]["saturated_steps"] for i in ids),
                     counts, extra, status=status)


def vehicle_records(stats: dict, ids) -> dict:
    """What the vehicles' flight controllers recorded: failsafes (time, vehicle, cause),
    parameter changes, refused commands and every MAVLink drop per link and reason."""
    failsafes, changes, drops = [], [], {}
    for i in ids:
        st = stats[f"plant-{i}"]
        failsafes += [{"t_s": e["t_s"], "vehicle": i, "cause": e["cause"], "text": e["text"]}
                      for e in st["events"] if e["kind"] == "failsafe"]
        changes += [dict(c, vehicle=i) for c in st["param_changes"]]
        links = {name: link["drops"] for name, link in st["links"].items()}
        links["setpoint_guard"] = st["setpoint_drops"]
        autopilot = stats[f"autopilot-{i}"]
        links["companion_signing"] = autopilot["link"].get("signing_drops", {})
        links["autopilot_measurements"] = autopilot.get("measurement_drops", {})
        if autopilot["link"].get("wrong_address"):
            links["autopilot_wrong_address"] = {"wrong_address": autopilot["link"]["wrong_address"]}
        drops[str(i)] = {k: v for k, v in links.items() if v}
    return {"failsafe_events": failsafes, "param_changes": changes, "mavlink_drops": drops,
            "refused_commands": sum(stats[f"plant-{i}"]["refused_commands"] for i in ids)}


def _sum_counters(dicts) -> dict:
    out: dict[str, int] = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out

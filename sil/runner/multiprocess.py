"""Lockstep and real-time runs: the harness starts the processes, then merges what
they wrote (raw per-tick rows, counters, the router's ledger) into the same
``SimResult`` an in-process run gives, so metrics, files and plots are shared.
"""
from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import numpy as np

from comms.zenoh_auth import credentials_dir
from runtime.config import LoadedScenario
from runtime.node_io import read_rows
from sil.runner.harness import run_children
from sil.runner.inprocess import SimResult
from sil.results.record import Recorder
from sil.results.run_stats import CHUNK_TICKS


class TickCursor:
    """Reads a node's rows (tick in column 0, increasing) window by window from a
    possibly disk-backed array, a block at a time."""

    BLOCK = 4096

    def __init__(self, rows: np.ndarray):
        self.rows, self.pos = rows, 0

    def before(self, end_tick: int) -> np.ndarray:
        """The next rows whose tick is < ``end_tick``."""
        out = []
        while self.pos < len(self.rows):
            block = np.asarray(self.rows[self.pos:self.pos + self.BLOCK])
            n = int(np.searchsorted(block[:, 0], end_tick))
            out.append(block[:n])
            self.pos += n
            if n < len(block):
                break
        return np.concatenate(out) if out else np.empty((0, self.rows.shape[1]))


def merge_rows(run_dir: Path, ids, dt_us: int, rec) -> dict:
    """Join plant truth and autopilot telemetry on (tick, vehicle) into ``rec``, in
    in-process row order, CHUNK_TICKS ticks at a time; returns the nodes' stats."""
    stats, cursors, last = {}, {}, -1
    for i in ids:
        for name in (f"plant-{i}", f"autopilot-{i}", f"estimates-{i}"):
            rows, stats[name] = read_rows(run_dir, name)
            rows = rows.reshape(-1, 4) if name.startswith("estimates") else rows
            cursors[name] = TickCursor(rows)
            stats[name]["last_tick"] = int(rows[-1, 0]) if len(rows) else -1
            if not name.startswith("estimates"):
                last = max(last, stats[name]["last_tick"])
    for a in range(0, last + 1, CHUNK_TICKS):
        truth, telem, est = {}, {}, {}
        for i in ids:
            truth[i] = {int(r[0]): tuple(r[1:].tolist()) for r in cursors[f"plant-{i}"].before(a + CHUNK_TICKS)}
            telem[i] = {int(r[0]): tuple(r[1:].tolist()) for r in cursors[f"autopilot-{i}"].before(a + CHUNK_TICKS)}
            for k, nb, own, other in cursors[f"estimates-{i}"].before(a + CHUNK_TICKS).tolist():
                est.setdefault((int(k), i), []).append((int(nb), own, other))
        for k in sorted(set.intersection(*(set(truth[i]) & set(telem[i]) for i in ids))):
            t_s = k * dt_us * 1e-6
            for i in ids:
                tel = telem[i][k]
                rec.add(t_s, i, truth[i][k], tel[:-1] + (int(tel[-1]),))
                rec.add_estimates(t_s, i, est.get((k, i), []))
    for name in [n for n in stats if n.startswith("estimates")]:
        del stats[name]
    return stats


def simulate_processes(loaded: LoadedScenario, mode: str, run_dir: Path,
                       scenario_file: Path, progress=None, recorder=None) -> SimResult:
    """Run the processes, then merge what they wrote into ``recorder`` (a ``Recorder``
    in memory by default, or a streaming ``sil.results.run_writer.RunWriter``)."""
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    # a run until the path end: its cap bounds it
    timeout = 120.0 + (2.0 if mode == "realtime" else 0.05) * scn.run_ticks() / scn.run.control_rate_hz
    signing = scn.mavlink.signing
    credentials_dir(loaded, run_dir)   # throwaway Zenoh credentials, before any process starts
    timing = run_children(scenario_file, run_dir, mode, ids, timeout,
                          throwaway_keys=signing.enabled and signing.generate, progress=progress)
    result = collect(loaded, mode, run_dir, "completed", recorder)
    result.extra["start_up_s"] = round(timing["start_up_s"], 3)   # until every process is ready
    return result


def collect(loaded: LoadedScenario, mode: str, run_dir: Path, status: str,
            recorder=None) -> SimResult:
    """Merge what the processes wrote (all of it, or what they had when stopped: on
    SIGTERM every node writes its rows so far) into a SimResult."""
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    dt_us = round(1e6 / scn.run.control_rate_hz)
    try:
        return _collect(run_dir, mode, ids, dt_us, status,
                        Recorder() if recorder is None else recorder, scn.run_ticks())
    finally:
        for name in ("raw", "ready", "keys", "failsafe"):   # made by this run; keys are throwaway
            shutil.rmtree(run_dir / name, ignore_errors=True)
        (run_dir / "progress.json").unlink(missing_ok=True)


def stopped_short(stats: dict, n_ticks: int, dt_us: int) -> str | None:
    """Why a run whose processes all ended well is not complete: a node's record ends
    before the run's last tick n_ticks - 1 (e.g. an autopilot told to stop early), or
    None. A run until the path end: n_ticks is its actual end (the router's)."""
    short = {name: st["last_tick"] for name, st in stats.items() if st["last_tick"] < n_ticks - 1}
    if not short:
        return None
    names = ", ".join(f"{n} at t = {(k + 1) * dt_us * 1e-6:g} s" + _why(stats[n])
                      for n, k in sorted(short.items()))
    return f"failed: records stop short of the run's {n_ticks * dt_us * 1e-6:g} s: {names}"


def _why(node_stats: dict) -> str:
    """How a node said it ended (runtime/node.py), when not as planned."""
    ended = node_stats.get("ended", "completed")
    return "" if ended == "completed" else f" ({ended})"


def _collect(run_dir: Path, mode: str, ids, dt_us: int, status: str, rec,
             n_ticks: int) -> SimResult:
    """``n_ticks``: the planned ticks; the router's ``end`` (when it decided one) says
    where the run actually ended (comms/router_process.py)."""
    router = json.loads((run_dir / "raw" / "router.json").read_text())
    end = router.get("end")
    if end is not None:
        n_ticks = end["last_tick"] + 1
    stats = merge_rows(run_dir, ids, dt_us, rec)
    if status == "completed":
        status = stopped_short(stats, n_ticks, dt_us) or status
    return node_result(mode, ids, dt_us, status, rec, stats, router)


def node_result(mode: str, ids, dt_us: int, status: str, rec, stats: dict,
                router: dict) -> SimResult:
    """The SimResult of rows merged into ``rec``, from the nodes' statistics (``stats``
    by node name, ``router`` the router's): counters, loops, CPU, vehicle records."""
    end = router.get("end")
    loops = [stats[f"{role}-{i}"]["loop"] or {} for role in ("plant", "autopilot") for i in ids]
    walls = [stats[f"autopilot-{i}"]["loop_wall_s"] for i in ids]
    extra = {
        "processes": 1 + 2 * len(ids),
        "deadline_misses": int(sum(l.get("deadline_misses", 0) for l in loops)),
        "loop_jitter_p99_ms": float(max((l.get("loop_jitter_p99_ms", 0.0) for l in loops),
                                        default=0.0)),
        "inbox_drops": _sum_counters(stats[f"autopilot-{i}"]["inbox_dropped"] for i in ids),
        # what the router dropped: by its link (a key not tx/<id> of the fleet, a DELETE)
        # and by its core (a codec sender not the key's, a stale READY, ...)
        "router_rejected": _sum_counters([router.get("link_dropped", {}), router["rejected"]]),
        "lost_vehicles": router.get("lost_vehicles", []),
    }
    if status == "completed" and end is not None:
        extra["end"] = end
    if "acoustic" in router:   # [channel] medium = "acoustic": the medium's summary
        extra["acoustic"] = router["acoustic"]
    if mode == "realtime" and status == "completed":
        plant_loops = [stats[f"plant-{i}"]["loop"] for i in ids]
        extra["pace"] = max(l["wall_s"] / l["sim_s"] for l in plant_loops)
        extra["delivery_lateness_p99_ms"] = router["delivery_lateness_p99_ms"]
        # how the loops were scheduled (run.realtime_priority): {"SCHED_FIFO 10": 6}
        extra["realtime_scheduling"] = dict(Counter(
            (l or {}).get("scheduling", "normal") for l in loops))
    extra.update(vehicle_records(stats, ids))
    counts = {k: router[k] for k in ("messages_submitted", "messages_delivered",
                                     "messages_dropped", "messages_in_flight")}
    if mode == "lockstep" and status == "completed":
        # clock datagrams dropped as malformed / not a vehicle's READY / not for this vehicle
        # and those the kernel dropped on a clock socket (kernel_drops)
        sockets = [router.get("clock", {})] + [stats[f"autopilot-{i}"]["clock"] for i in ids]
        extra["clock_rejected"] = _sum_counters(
            [router["clock_rejected"]] + [stats[f"autopilot-{i}"]["clock"]["rejected"] for i in ids]
            + [{"kernel_drops": c["kernel_drops"]} for c in sockets if c.get("kernel_drops")])
        extra["autopilot_time_split_s"] = {
            i: {k: stats[f"autopilot-{i}"]["loop"][k]
                for k in ("release_s", "measurement_s", "compute_s", "wall_s")} for i in ids}
    ticks = rec.whole_ticks(len(ids))
    if mode == "lockstep" and ticks:
        per_tick = {name: 1e6 * (st["loop"] or {}).get("loop_cpu_s", 0.0) / ticks
                    for name, st in stats.items()}
        per_tick["router"] = 1e6 * (router.get("loop_cpu_s") or 0.0) / ticks
        extra["loop_cpu_us_per_tick"] = {k: round(v, 1) for k, v in sorted(per_tick.items())}
    extra["cpu_s"] = {name: round(st["cpu"]["user_s"] + st["cpu"]["sys_s"], 3)
                      for name, st in sorted(stats.items())}
    extra["cpu_s"]["router"] = round(router["cpu"]["user_s"] + router["cpu"]["sys_s"], 3)
    return SimResult(rec, max((w or 0.0) for w in walls), ticks * dt_us * 1e-6,
                     sum(stats[f"plant-{i}"]["steps"] for i in ids),
                     sum(stats[f"plant-{i}"]["saturated_steps"] for i in ids),
                     counts, extra, status=status)


def vehicle_records(stats: dict, ids) -> dict:
    """What the vehicles' flight controllers recorded: failsafes (time, vehicle, cause),
    parameter changes, refusals per vehicle, kind and reason (and the fleet's refused
    commands and parameter requests), and every MAVLink drop per link and reason, the
    kernel's (``kernel_drops``) included."""
    failsafes, changes, drops, refusals = [], [], {}, {}
    for i in ids:
        st = stats[f"plant-{i}"]
        if st.get("refusals"):
            refusals[str(i)] = st["refusals"]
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
        if autopilot["link"]["udp"].get("kernel_drops"):   # the autopilot's MAVLink socket
            links["autopilot_kernel"] = {"kernel_drops": autopilot["link"]["udp"]["kernel_drops"]}
        drops[str(i)] = {k: v for k, v in links.items() if v}
    return {"failsafe_events": failsafes, "param_changes": changes, "mavlink_drops": drops,
            "refused_commands": sum(stats[f"plant-{i}"]["refused_commands"] for i in ids),
            "refused_params": sum(sum(r.get("params", {}).values()) for r in refusals.values()),
            "refusals": refusals}


def _sum_counters(dicts) -> dict:
    out: dict[str, int] = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out

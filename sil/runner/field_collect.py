"""``cpf collect PATH...``: a field run's node directories merged into one run's results
(docs/deployment.md, "Collecting a field run").

The rows are joined on (tick, vehicle) as ``cpf run`` joins them (sil/runner/
multiprocess.py), into the same recorder, so a complete collection gives the same
files and numbers. What a field run may lack is named, never guessed: a tick every
vehicle has no row for is left out of the time series (a gap, listed); a vehicle with
no plant truth (a real boat, a lost disk) is placed where it reported it was (its
tlog's ODOMETRY or GLOBAL_POSITION_INT: ``position_source`` "reported"); a node that
is missing, ends early, restarted or left no report makes ``status`` "partial: ...".
Nothing is read from the inputs but through sil/runner/field_sources.py's checks, and
nothing is written there.
"""
from __future__ import annotations

from pathlib import Path

from comms.tlog_reader import reported_states
from runtime.config import LoadedScenario, load_scenario
from runtime.errors import ConfigError
from runtime.files import read_toml
from sil.results.run_stats import CHUNK_TICKS
from sil.runner.field_sources import (Found, TickRows, copy_ledger, read_json,
                                      read_node_rows, states_array)
from sil.runner.multiprocess import node_result

ZERO_CPU = {"user_s": 0.0, "sys_s": 0.0}
# what a node that left no (or a partial) report stands in with: nothing counted
PLANT_DEFAULTS = {"loop": None, "steps": 0, "saturated_steps": 0, "cpu": ZERO_CPU, "events": [],
                  "param_changes": [], "links": {}, "setpoint_drops": {}, "refused_commands": 0,
                  "refusals": {}}
AUTOPILOT_DEFAULTS = {"loop": None, "loop_wall_s": None, "inbox_dropped": {}, "cpu": ZERO_CPU,
                      "link": {"udp": {}}, "clock": {}, "measurement_drops": {}}
MESSAGE_KEYS = ("messages_submitted", "messages_delivered", "messages_dropped",
                "messages_in_flight")
ROUTER_DEFAULTS = {"rejected": {}, "clock_rejected": {}, "cpu": ZERO_CPU, "loop_cpu_s": None}
PATH_KEYS = (("zenoh", "credentials_dir"), ("mavlink", "signing", "companion_key_file"),
             ("mavlink", "signing", "gcs_key_file"))


# ---- the scenario ------------------------------------------------------------------------

def _identity(table: dict) -> tuple:
    """(run name, fleet, vehicle ids) of a resolved scenario table: which run it is."""
    def get(*keys):
        v = table
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        return v
    ids = sorted(v.get("id") for v in get("vehicles") or [] if isinstance(v, dict)
                 and isinstance(v.get("id"), int))
    return get("run", "name"), get("endpoints", "fleet") or "fleet", tuple(ids)


def _without_paths(table: dict) -> dict:
    """The table without the host's file paths (vehicle models, keys, credentials)."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in table.items()}
    out["vehicles"] = [{k: x for k, x in v.items() if k != "model"} if isinstance(v, dict) else v
                       for v in table.get("vehicles") or []]
    for keys in PATH_KEYS:
        d = out
        for k in keys[:-1]:
            d = d.get(k) if isinstance(d, dict) else None
            if isinstance(d, dict):
                d = dict(d)
        if isinstance(d, dict):
            d.pop(keys[-1], None)
    return out


def _name(ident: tuple) -> str:
    return f"run {ident[0]!r} (fleet {ident[1]!r}, vehicles {list(ident[2])})"


def choose_scenario(given: Path | None, found: Found) -> tuple[LoadedScenario, str, list[str]]:
    """The scenario of the run: ``given`` (--scenario), or the scenario.resolved.toml the
    nodes wrote; refused if the directories hold two runs (or not ``given``'s), naming
    both. Returns (loaded, where it came from, notes on other differences)."""
    tables = {p: read_toml(p, "scenario file") for p in found.scenarios}
    if given is not None:
        loaded, source = load_scenario(given), str(given)
        ref = loaded.resolved_dict()
    elif tables:
        source = str(next(iter(tables)))
        ref = tables[Path(source)]
        try:
            loaded = load_scenario(source)
        except ConfigError as exc:
            raise ConfigError(f"{exc}; the run's scenario can be given with --scenario") from None
    else:
        raise ConfigError("collect: no scenario.resolved.toml in the directories (nodes of an "
                          "older version): give the run's scenario with --scenario")
    notes = []
    for path, table in tables.items():
        if _identity(table) != _identity(ref):
            raise ConfigError(f"collect: {path} is {_name(_identity(table))}, but {source} is "
                              f"{_name(_identity(ref))}: two different runs; collect each alone")
        a, b = _without_paths(table), _without_paths(ref)
        differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        if differ:
            notes.append(f"{path} differs from {source} in {differ} (using {source})")
    found.check_unique()   # after the runs' names: two runs are named as such
    return loaded, source, notes


# ---- the merge ---------------------------------------------------------------------------

def _t(k: int, dt_us: int) -> float:
    return round(k * dt_us * 1e-6, 6)


def _span(a: int, b: int, dt_us: int) -> str:
    return f"t = {_t(a, dt_us):g}-{_t(b + 1, dt_us):g} s"


def reported_rows(found: Found, loaded: LoadedScenario, i: int, dt_us: int, max_tick: int):
    """Rows (tick, *state) of vehicle ``i`` from the first tlog that holds its state: the
    autopilot's (what it received), else the plant's; (rows, file, message kind)."""
    scn = loaded.scenario
    for node, name in ((f"autopilot-{i}", f"vehicle-{i}.tlog"), (f"plant-{i}", f"fc-{i}.tlog")):
        path = found.file(node, "mavlink", name)
        if path is None or not path.is_file():
            continue
        states, kind, _ = reported_states(path, i, dt_us, scn.mavlink.tlog_epoch_s * 1_000_000,
                                          (scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg))
        states = {k: v for k, v in states.items() if k <= max_tick}
        if states:
            return states_array(states), path, kind
    return None, None, None


def collect_field(loaded: LoadedScenario, found: Found, rec, ledger: Path) -> tuple:
    """Merge the nodes ``found`` into ``rec``, the router's ledger into ``ledger``
    (router.jsonl of the new run directory); (SimResult, record) where the record has
    ``position_source``, ``gaps``, ``issues`` (what makes the status partial), the
    ``nodes`` as read and the ledger's counts."""
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    dt_us = round(1e6 / scn.run.control_rate_hz)
    max_tick = scn.run_ticks()
    strays = sorted(n for n in found.home_of if n != "router" and int(n.split("-")[1]) not in ids)
    if strays:
        raise ConfigError(f"collect: {strays[0]} (in {found.home_of[strays[0]]}) is not a vehicle "
                          f"of the scenario (vehicles {ids}): another run's node?")
    issues, nodes, stats, cursors, source = [], {}, {}, {}, {}
    for i in ids:
        for name in (f"autopilot-{i}", f"estimates-{i}", f"plant-{i}"):
            got = read_node_rows(found, name)
            nodes[name] = got
            if got is not None and name.startswith(("plant", "autopilot")):
                stats[name] = got.stats
        ap = nodes[f"autopilot-{i}"]
        if ap is None or not len(ap.rows):
            where = "missing" if ap is None else f"has no rows ({ap.path})"
            raise ConfigError(f"collect: autopilot-{i} {where}: vehicle {i}'s gamma, targets and "
                              "broadcasts are in its rows alone; nothing to merge without them")
        cursors[f"autopilot-{i}"] = TickRows(str(ap.path), ap.rows, max_tick)
        est = nodes[f"estimates-{i}"]
        if est is None:
            issues.append(f"estimates-{i} missing: the estimator desync without vehicle {i}'s")
        elif len(est.rows):
            cursors[f"estimates-{i}"] = TickRows(str(est.path), est.rows, max_tick, per_tick=True)
        plant = nodes[f"plant-{i}"]
        if plant is not None and len(plant.rows):
            cursors[f"plant-{i}"] = TickRows(str(plant.path), plant.rows, max_tick)
            source[str(i)] = "truth"
            continue
        rows, path, kind = reported_rows(found, loaded, i, dt_us, max_tick)
        if rows is None:
            raise ConfigError(f"collect: vehicle {i}: no plant rows (plant-{i} "
                              f"{'missing' if plant is None else 'has none'}) and no tlog with "
                              f"its reported positions (mavlink/vehicle-{i}.tlog or fc-{i}.tlog)")
        cursors[f"plant-{i}"] = TickRows(f"{path} ({kind})", rows, max_tick)
        source[str(i)] = "reported"
        issues.append(f"plant-{i} {'missing' if plant is None else 'has no rows'}: vehicle {i}'s "
                      f"positions reported ({path.name}, {kind})")
    router, ledger_counts, ledger_note = _router(found, ledger)
    ticks, merged_gaps = _merge(ids, cursors, rec, dt_us)
    last = router.get("end", {}).get("last_tick") if isinstance(router.get("end"), dict) else None
    n_ticks = last + 1 if isinstance(last, int) and 0 <= last < max_tick else None
    n_ticks = n_ticks or (max_tick if scn.run.duration_s is not None else
                          1 + max(c.last for c in cursors.values()))
    issues += _node_issues(nodes, cursors, source, n_ticks, dt_us) + ledger_note
    mode = _mode(stats)
    status = "partial: " + "; ".join(issues) if issues else "completed"
    full = {f"plant-{i}": {**PLANT_DEFAULTS, **stats.get(f"plant-{i}", {})} for i in ids}
    full.update({f"autopilot-{i}": {**AUTOPILOT_DEFAULTS, **stats.get(f"autopilot-{i}", {})}
                 for i in ids})
    try:
        result = node_result(mode, ids, dt_us, status, rec, full, {**ROUTER_DEFAULTS, **router})
    except (KeyError, TypeError, ValueError, AttributeError, ZeroDivisionError) as exc:
        raise ConfigError(f"collect: the nodes' statistics (raw/*.json) lack what a node's "
                          f"report holds ({type(exc).__name__}: {exc}): edited, or of another "
                          "version? Remove a node's json to read its rows without it") from None
    reported = {name for name, st in stats.items() if "cpu" in st} | \
        ({"router"} if "cpu" in router else set())
    for key in ("cpu_s", "loop_cpu_us_per_tick"):
        if key in result.extra:
            result.extra[key] = {k: v for k, v in result.extra[key].items() if k in reported}
    result.extra["processes"] = len(found.home_of)
    gaps = [{"node": name, "t_s": [_t(a, dt_us), _t(b + 1, dt_us)], "ticks": b - a + 1}
            for name, c in cursors.items() if not name.startswith("estimates") for a, b in c.gaps]
    record = {"position_source": source, "mode": mode, "ticks": ticks, "nodes": nodes,
              "gaps": gaps, "timeseries_gaps": [[_t(a, dt_us), _t(b + 1, dt_us)]
                                                for a, b in merged_gaps],
              "issues": issues, "router": router, "ledger": ledger_counts}
    return result, record


def _merge(ids, cursors: dict, rec, dt_us: int):
    """Ticks every vehicle has a position and telemetry for, in tick order, vehicles in
    id order (as sil/runner/multiprocess.py merge_rows); (ticks merged, [(first, last)
    tick of each stretch left out])."""
    needed = [cursors[f"{r}-{i}"] for i in ids for r in ("plant", "autopilot")]
    merged, prev, gaps = 0, -1, []
    while True:
        nexts = [c.next_tick() for c in needed]
        if any(n is None for n in nexts):
            break    # a vehicle has no rows left: no whole tick can follow
        a = max(nexts) // CHUNK_TICKS * CHUNK_TICKS   # no whole tick before the latest next
        end = a + CHUNK_TICKS
        truth, telem, est = {}, {}, {}
        for i in ids:
            truth[i] = _by_tick(cursors[f"plant-{i}"].before(end))
            telem[i] = _by_tick(cursors[f"autopilot-{i}"].before(end))
            if f"estimates-{i}" in cursors:
                for k, nb, own, other in cursors[f"estimates-{i}"].before(end).tolist():
                    est.setdefault((int(k), i), []).append((int(nb), own, other))
        for k in sorted(set.intersection(*(set(truth[i]) & set(telem[i]) for i in ids))):
            if k > prev + 1:
                gaps.append((prev + 1, k - 1))
            prev, merged = k, merged + 1
            t_s = k * dt_us * 1e-6
            for i in ids:
                tel = telem[i][k]
                rec.add(t_s, i, truth[i][k], tel[:-1] + (int(tel[-1]),))
                rec.add_estimates(t_s, i, est.get((k, i), []))
    return merged, gaps


def _by_tick(rows) -> dict:
    return {int(r[0]): tuple(r[1:].tolist()) for r in rows}


def _router(found: Found, ledger: Path) -> tuple[dict, dict | None, list[str]]:
    """The router's statistics (raw/router.json; the ledger's counts if it left none),
    router.jsonl copied to ``ledger`` (its counts; None: no ledger), and what is missing."""
    if "router" not in found.home_of:
        return dict.fromkeys(MESSAGE_KEYS), None, [
            "router missing: no ledger, message counts or link statistics"]
    src, path = found.file("router", "router.jsonl"), found.file("router", "raw", "router.json")
    counts = copy_ledger(src, ledger) if src.exists() else None
    notes = [] if counts is None else \
        [f"router.jsonl: {counts['unreadable_lines']} unreadable lines skipped"] \
        if counts["unreadable_lines"] else []
    if not path.exists():
        if counts is None:
            return dict.fromkeys(MESSAGE_KEYS), None, ["router left neither raw/router.json "
                                                       "nor router.jsonl"]
        upto = counts["last_t_send"]
        cut = ", its cut last line skipped" if counts["partial_last_line"] else ""
        return dict(counts["messages"]), counts, notes + [
            "router left no raw/router.json (killed?): message counts from its ledger"
            + (f", messages sent up to t = {upto:g} s{cut}" if upto is not None else cut)]
    router = read_json(path, "router statistics file")
    missing = [k for k in MESSAGE_KEYS if not isinstance(router.get(k), int)]
    if missing:
        raise ConfigError(f"router statistics file {path}: no {missing[0]}: not a router's report")
    if counts is None:
        notes.append("router.jsonl missing: no ledger (message counts from raw/router.json)")
    ended = router.get("ended", "completed")
    if ended != "completed":
        notes.append(f"router ended: {ended}")
    return router, counts, notes


def _node_issues(nodes: dict, cursors: dict, source: dict, n_ticks: int,
                 dt_us: int) -> list[str]:
    """A node whose rows end before the run's last tick, restarted, left gaps or no report."""
    out = []
    for name, node in nodes.items():
        c = cursors.get(name)
        if node is None or c is None or name.startswith("estimates") or \
                source.get(name.split("-")[1]) == "reported" and name.startswith("plant"):
            continue
        ended = node.stats.get("ended", "completed")
        if ended == "running":
            ended = "no report (killed?)"
        why = "" if ended == "completed" else f" (ended: {ended})"
        if node.read.get("missing_rows"):
            why += (f" (its file lacks {node.read['missing_rows']} rows its json counts: "
                    "a cut copy?)")
        if c.last < n_ticks - 1:
            out.append(f"{name} rows end at t = {_t(c.last + 1, dt_us):g} s{why}")
        elif ended != "completed":
            out.append(f"{name} ended: {ended}")
        if c.gap_count and node.read["instances"] > 1:   # else ticks a late node skipped
            spans = ", ".join(_span(a, b, dt_us) for a, b in c.gaps[:3])
            more = f" and {c.gap_count - 3} more" if c.gap_count > 3 else ""
            restarts = node.read["instances"] - 1
            out.append(f"{name} has no rows for {spans}{more} ({restarts} restart"
                       + ("s)" if restarts > 1 else ")"))
        if node.read.get("overlap_rows"):
            out.append(f"{name}: {node.read['overlap_rows']} rows dropped, a later instance's "
                       "ticks went back over them")
    return out


def _mode(stats: dict) -> str:
    """How the nodes kept time: an autopilot's clock counters hold its lockstep socket's
    rejections in lockstep, its mission time in real time (None: before the mission time)."""
    clocks = [st["clock"] for name, st in stats.items() if name.startswith("autopilot")
              and "clock" in st]
    if not clocks:
        return "field"
    return "lockstep" if any(isinstance(c, dict) and "rejected" in c for c in clocks) \
        else "realtime"

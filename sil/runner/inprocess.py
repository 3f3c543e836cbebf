"""In-process mode: every node of a run wired with in-memory transports in one process.

Tick k for every vehicle, in id order: the autopilot steps on measurement k and the
messages delivered for tick k; then the bus releases tick k's messages; then every
plant integrates tick k's setpoint to produce measurement k+1. This is the order
the lockstep multi-process run enforces with messages, so both give equal numbers.
A run until the path end stops after tick K = K0 + L (runtime/run_end.py), K0 the
tick whose step took the last target to the path's end, L the router's lookahead.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from autopilot.build import autopilot_node, control_period_us
from comms.build import channel_from_scenario
from comms.channel import Channel
from comms.inmemory import InMemoryBus
from comms.mavlink_codec import quantize_measurement, quantize_setpoint
from runtime.config import LoadedScenario
from runtime.run_end import RunEnd
from runtime.signals import Setpoint
from sil.vehicle.build import flight_controller, plant_node
from sil.results.record import Recorder
from sil.results.run_stats import CHUNK_TICKS
from sil.results.run_writer import uninterrupted


@dataclass
class SimResult:
    recorder: Recorder
    wall_time_s: float
    sim_time_s: float
    plant_steps: int
    saturated_steps: int
    message_counts: dict = field(default_factory=dict)   # ledger fates (Channel.counts)
    extra: dict = field(default_factory=dict)            # mode-specific metrics
    channel: Channel | None = None                       # in-process: the ledger itself
    status: str = "completed"                            # or "interrupted", "failed: <why>"


def simulate(loaded: LoadedScenario, progress=None, recorder=None, ledger=None) -> SimResult:
    """Run the scenario to its duration; ``progress(ticks_done)`` is called now and then.
    ``recorder``: where the rows go, a ``Recorder`` in memory (default) or a
    ``sil.results.run_writer.RunWriter`` streaming to the run directory. ``ledger(records)``:
    if given, settled ledger records are handed to it every CHUNK_TICKS ticks (taken
    out of the channel; the caller takes the rest at the end), else all stay."""
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles)
    plants = {i: plant_node(loaded, i) for i in ids}
    autopilots = {i: autopilot_node(loaded, i) for i in ids}
    # each vehicle's flight controller, armed and in GUIDED at t = 0 as the companion's
    # start sequence leaves it in the multi-process modes (autopilot/companion.py)
    fcs = {i: flight_controller(loaded, i) for i in ids}
    for fc in fcs.values():
        fc.start_guided(0.0)
        fc.state.on_companion_heartbeat(0.0)
    hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
    # ground truth for distance-dependent delays: positions when the message is sent
    bus = InMemoryBus(channel_from_scenario(scn, lambda t_s: {i: p.truth[:2] for i, p in plants.items()}),
                      {v.id: v.initial.gamma_m for v in scn.vehicles}, scn.max_gamma_rate_mps())
    dt_us = control_period_us(scn)
    n_ticks = scn.run_ticks()
    # the lockstep router's lookahead (comms/router.py), so both modes end at the same tick
    end = RunEnd(ids, n_ticks, bus.channel.min_delay_us() // dt_us, scn.until_path_end)
    length = scn.path_length_m()
    rec = Recorder() if recorder is None else recorder
    # Measurements and setpoints pass through MAVLink's float32 rounding, as on the wire.
    meas = {i: quantize_measurement(plants[i].measurement()) for i in ids}
    setpoints = {}
    every = max(1, n_ticks // 100)
    wall0 = time.perf_counter()
    nodes = [(i, plants[i], autopilots[i], fcs[i]) for i in ids]
    status = "completed"
    try:
        _loop(end, length, dt_us, nodes, meas, setpoints, hb_every, rec, bus, progress, every,
              ledger)
    except KeyboardInterrupt:   # Ctrl-C: keep what was recorded, say so
        status = "interrupted"
        rec.trim_to_whole_ticks(len(ids))
    wall = time.perf_counter() - wall0
    if progress is not None and status == "completed":
        progress(n_ticks)
    ticks = rec.whole_ticks(len(ids))
    extra = {"inbox_drops": bus.drops(), "processes": 1, **vehicle_records(fcs)}
    if status == "completed":
        extra["end"] = end.summary(dt_us, ticks - 1)
    return SimResult(rec, wall, ticks * dt_us * 1e-6,
                     sum(p.steps for p in plants.values()),
                     sum(p.saturated_steps for p in plants.values()),
                     bus.channel.counts(), extra, bus.channel, status)


def _loop(end, length, dt_us, nodes, meas, setpoints, hb_every, rec, bus, progress, every,
          ledger) -> None:
    """Tick k for every vehicle (see the module docstring for the order), while ``end``
    (a RunEnd) says tick k is part of the run; a target whose step leaves its gamma at
    or past ``length`` [m] has arrived at tick k."""
    add, add_estimates, take, send = rec.add, rec.add_estimates, bus.take, bus.send
    k = -1
    while end.runs(k + 1):
        k += 1
        t_s = k * dt_us * 1e-6
        if ledger is not None and k % CHUNK_TICKS == 0:   # everything before t_k is sent
            with uninterrupted():
                ledger(bus.channel.take_settled(t_s))
        for i, plant, autopilot, fc in nodes:
            sp, outbox, telemetry = autopilot.step(meas[i], take(i))
            if k % hb_every == 0:
                fc.state.on_companion_heartbeat(t_s)
            add(t_s, i, plant.state, telemetry)
            add_estimates(t_s, i, autopilot.estimates)
            for msg in outbox:
                send(msg)
            setpoints[i] = quantize_setpoint(sp)
            if autopilot.gamma >= length:   # gamma after the step: gamma(t_k+1)
                end.arrive(i, k)
        bus.release((k + 1) * dt_us)
        for i, plant, _, fc in nodes:
            # the plant process's order: failsafes, the guard, then the references
            fc.state.check(t_s)
            reason = fc.accept(setpoints[i], t_s)
            if reason is not None:
                fc.drops[reason] = fc.drops.get(reason, 0) + 1
            u, r, motors_on = fc.references()
            meas[i] = quantize_measurement(plant.advance(Setpoint(plant.t_us, u, r), motors_on))
        if progress is not None and k % every == 0:
            progress(k)


def vehicle_records(fcs: dict) -> dict:
    """What the flight controllers recorded, as the multi-process modes report it
    (sil/runner/multiprocess.py): no MAVLink here, so no drops and no refused commands."""
    return {
        "failsafe_events": [{"t_s": e.t_s, "vehicle": i, "cause": e.cause, "text": e.text}
                            for i, fc in fcs.items() for e in fc.state.events
                            if e.kind == "failsafe"],
        "param_changes": [dict(c._asdict(), vehicle=i) for i, fc in fcs.items()
                          for c in fc.params.changes],
        "mavlink_drops": {str(i): {"setpoint_guard": fc.drops} if fc.drops else {}
                          for i, fc in fcs.items()},
        "refused_commands": 0,
        "lost_vehicles": [],   # real time only (comms/router_process.py)
    }

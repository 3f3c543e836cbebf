"""In-process mode: the nodes without their transports, in one process.

Each vehicle runs the same two steps its processes run: the autopilot's
(autopilot/step.py: the intake, with the inbox filter and measurement plausibility,
then the node) and the vehicle's (sil/vehicle/step.py: failsafes, the guard, the
references, the dynamics). Tick k for every vehicle, in id order: the autopilot steps on
measurement k and the messages delivered for tick k; then the bus releases tick k's
messages through each recipient's intake; then every vehicle integrates tick k's
setpoint to produce measurement k+1. This is the order the lockstep multi-process run
enforces with messages, so both give equal numbers.
A run until the path end stops after tick K = K0 + L (runtime/run_end.py), K0 the
tick whose step took the last target to the path's end, L the router's lookahead.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from autopilot.build import autopilot_node, control_period_us
from autopilot.step import AutopilotStep
from comms.build import channel_from_scenario
from comms.channel import Channel
from comms.inmemory import InMemoryBus
from comms.mavlink_codec import quantize_measurement, quantize_setpoint
from runtime.config import LoadedScenario
from runtime.run_end import RunEnd
from sil.vehicle.build import flight_controller, plant_node
from sil.vehicle.faces import face_for
from sil.vehicle.step import VehicleStep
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
    autopilots = {i: AutopilotStep(autopilot_node(loaded, i), [j for j in ids if j != i],
                                   scn.max_gamma_rate_mps(), scn.path_length_m()) for i in ids}
    # each vehicle's flight controller, armed and in GUIDED at t = 0 as the companion's
    # start sequence leaves it in the multi-process modes (autopilot/companion.py)
    fcs = {i: flight_controller(loaded, i) for i in ids}
    for fc in fcs.values():
        fc.start_guided(0.0)
        fc.state.on_companion_heartbeat(0.0)
    hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
    # ground truth for distance-dependent delays: positions when the message is sent
    bus = InMemoryBus(channel_from_scenario(scn, lambda t_s: {i: p.truth[:2] for i, p in plants.items()}))
    profiles = {v.id: v.profile for v in scn.vehicles}
    faults = [(f.vehicle, f.tick, f.kind) for f in scn.faults.measurements]
    vehicles = {i: VehicleStep(plants[i], fcs[i], face_for(profiles[i])(scn.ardupilot, None),
                               control_period_us(scn), [(t, kind) for j, t, kind in faults if j == i])
                for i in ids}
    dt_us = control_period_us(scn)
    n_ticks = scn.run_ticks()
    # the lockstep router's lookahead (comms/router.py), so both modes end at the same tick
    end = RunEnd(ids, n_ticks, bus.channel.min_delay_us() // dt_us, scn.until_path_end)
    rec = Recorder() if recorder is None else recorder
    # Measurements and setpoints pass through MAVLink's float32 rounding, as on the wire.
    meas = {i: list(map(quantize_measurement, vehicles[i].measurements(0))) for i in ids}
    setpoints = {}
    every = max(1, n_ticks // 100)
    wall0 = time.perf_counter()
    nodes = [(i, plants[i], autopilots[i], vehicles[i]) for i in ids]
    status = "completed"
    try:
        _loop(end, dt_us, nodes, meas, setpoints, hb_every, rec, bus, progress, every,
              ledger)
    except KeyboardInterrupt:   # Ctrl-C: keep what was recorded, say so
        status = "interrupted"
        rec.trim_to_whole_ticks(len(ids))
    wall = time.perf_counter() - wall0
    if progress is not None and status == "completed":
        progress(n_ticks)
    ticks = rec.whole_ticks(len(ids))
    extra = {"inbox_drops": inbox_drops(autopilots), "processes": 1,
             **vehicle_records(fcs, autopilots)}
    if status == "completed":
        extra["end"] = end.summary(dt_us, ticks - 1)
    if hasattr(bus.channel, "acoustic_summary"):   # [channel] medium = "acoustic"
        extra["acoustic"] = bus.channel.acoustic_summary(ticks * dt_us * 1e-6)
    return SimResult(rec, wall, ticks * dt_us * 1e-6,
                     sum(p.steps for p in plants.values()),
                     sum(p.saturated_steps for p in plants.values()),
                     bus.channel.counts(), extra, bus.channel, status)


def _loop(end, dt_us, nodes, meas, setpoints, hb_every, rec, bus, progress, every,
          ledger) -> None:
    """Tick k for every vehicle (see the module docstring for the order), while ``end``
    (a RunEnd) says tick k is part of the run."""
    add, add_estimates, send = rec.add, rec.add_estimates, bus.send
    inbox = {i: [] for i, *_ in nodes}
    steps = {i: autopilot for i, _, autopilot, _ in nodes}
    k = -1
    while end.runs(k + 1):
        k += 1
        t_s = k * dt_us * 1e-6
        if ledger is not None and k % CHUNK_TICKS == 0:   # everything before t_k is sent
            with uninterrupted():
                ledger(bus.channel.take_settled(t_s))
        for i, plant, autopilot, vehicle in nodes:
            m = autopilot.take(k, meas[i])   # the forged samples of tick k, then the genuine one
            if m is None:   # a process would wait for it until it stalls
                raise RuntimeError(f"autopilot {i}: measurement {k} dropped as implausible "
                                   f"({autopilot.measurement_drops})")
            sp, outbox, telemetry = autopilot.step(k, m, inbox[i])
            inbox[i] = []
            if k % hb_every == 0:
                vehicle.fc.state.on_companion_heartbeat(t_s)
            add(t_s, i, plant.state, telemetry)
            add_estimates(t_s, i, autopilot.node.estimates)
            for msg in outbox:
                send(msg)
            setpoints[i] = quantize_setpoint(sp)
            if autopilot.arrival == k:
                end.arrive(i, k)
        t_next = (k + 1) * dt_us
        for dst, payload in bus.release(t_next):
            msg = steps[dst].payload(payload, t_next * 1e-6)
            if msg is not None:
                inbox[dst].append(msg)
        for i, plant, _, vehicle in nodes:
            vehicle.control_tick(setpoints[i])
            meas[i] = list(map(quantize_measurement, vehicle.measurements(k + 1)))
        if progress is not None and k % every == 0:
            progress(k)


def inbox_drops(autopilots: dict) -> dict[str, int]:
    """The fleet's inbox filter drops, summed by reason."""
    total: dict[str, int] = {}
    for step in autopilots.values():
        for reason, count in step.filter.dropped.items():
            total[reason] = total.get(reason, 0) + count
    return total


def vehicle_records(fcs: dict, autopilots: dict) -> dict:
    """What the flight controllers and the autopilots' intakes recorded, as the
    multi-process modes report it (sil/runner/multiprocess.py): no MAVLink links here, so
    no link drops and no refusals."""
    return {
        "failsafe_events": [{"t_s": e.t_s, "vehicle": i, "cause": e.cause, "text": e.text}
                            for i, fc in fcs.items() for e in fc.state.events
                            if e.kind == "failsafe"],
        "param_changes": [dict(c._asdict(), vehicle=i) for i, fc in fcs.items()
                          for c in fc.params.changes],
        "mavlink_drops": {str(i): {k: v for k, v in (
            ("setpoint_guard", fc.drops),
            ("autopilot_measurements", autopilots[i].measurement_drops)) if v}
            for i, fc in fcs.items()},
        "refused_commands": 0, "refused_params": 0, "refusals": {},
        "lost_vehicles": [],   # real time only (comms/router_process.py)
    }

"""``cpf autopilot``: one vehicle's CPF autopilot as a process (companion computer).

Reads measurements over MAVLink from its plant (or a real vehicle), gamma messages
over Zenoh from the router; runs the node; sends setpoints over MAVLink and its
gamma messages over Zenoh. The life cycle is the one every node shares
(runtime/node.py); how this vehicle keeps time with the fleet, lockstep or real time,
is autopilot/timing.py. Lockstep: tick k runs once the router's RELEASE(k, n), the
first n payloads of the rx key (all that is due by t_k) and measurement k are in hand;
then READY(k+1, sent) tells the router how many payloads this vehicle has put on its
tx key by the end of tick k. Real time: each new measurement (the plant's fixed-rate
loop) drives a tick.

A run until the path end (docs/design.md section 5, "The end of a run"): every READY
says whether this vehicle's target has reached the end of the path; the router ends
the run with END(K+1) (lockstep) or a STOP message (real time), and the autopilot,
after its last tick, disarms the vehicle and asks it to shut down (MAVLink
COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 0, then MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
param1 2), each re-sent until acknowledged, within SHUTDOWN_S.
"""
from __future__ import annotations

import time

from autopilot import companion, joining
from autopilot.profiles import side_for
from autopilot.build import autopilot_node
from autopilot.step import AutopilotStep
from autopilot.timing import RESEND_READY_S, LockstepTime, RealtimeTime
from comms.mavlink_codec import AUTOPILOT_COMPONENT, MAV_TYPES
from comms.mavlink_port import MavlinkPort
from comms.link_signing import link_signing
from comms.mavlink_vehicle import CMD_ARM_DISARM, CMD_SHUTDOWN, VehicleCodec
from comms.messages import CLOCK, LOST, STOP, GammaMessage, encode
from comms.zenoh_auth import node_auth
from comms.zenoh_bus import VehicleLink
from runtime.config import LoadedScenario
from runtime.endpoints import (autopilot_address, autopilot_clock_address, plant_address,
                               router_clock_address, router_endpoint)
from runtime.node import Node
from runtime.node_io import RowLog, Stalled
from runtime.signals import Measurement, Setpoint

RESEND_S = 0.05        # re-send the last setpoint after this much silence from the plant
CONNECT_S = companion.CONNECT_S   # the router, then the vehicle, must answer within this
SHUTDOWN_S = 10.0      # disarm and shutdown at the end of a run until the path end, each
NAMED_VALUES = (("gamma", 0), ("v_tilde", 2), ("gamma_dot", 1))  # Telemetry indices


class AutopilotProcess(Node):
    def __init__(self, loaded: LoadedScenario, vehicle_id: int, run_dir, mode: str = "lockstep"):
        scn = loaded.scenario
        self.vid, self.run_dir = vehicle_id, run_dir
        self.name, self.ready_name = f"autopilot {vehicle_id}", f"autopilot-{vehicle_id}"
        self.node = autopilot_node(loaded, vehicle_id)
        self.dt_us = self.node.cfg.dt_us
        self.period_s = self.dt_us * 1e-6
        self.n_ticks = scn.run_ticks()   # the fixed duration's, or the cap's
        self.realtime_priority = scn.run.realtime_priority
        self.until_path_end = scn.until_path_end
        self.stop_requested = False       # real time: the router's STOP came
        self.hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
        self.tel_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.telemetry_hz))
        self.mav_type = MAV_TYPES[scn.mavlink.vehicle_type]
        tlog = (run_dir / "mavlink" / f"vehicle-{vehicle_id}.tlog") if run_dir else None
        if tlog:
            tlog.parent.mkdir(parents=True, exist_ok=True)
        # the vehicle, not this companion, talks to a ground station (sil/vehicle/links.py)
        signing = link_signing(loaded, run_dir, vehicle_id).get("companion", {})
        # what this autopilot drives (autopilot/profiles/): bring-up, kept state, its loop
        self.side = side_for(next(v for v in scn.vehicles if v.id == vehicle_id).profile)(scn)
        self.stock = self.side.state    # a stock boat's state from its streams, or None
        self.port = MavlinkPort(vehicle_id, AUTOPILOT_COMPONENT,
                                autopilot_address(scn, vehicle_id), plant_address(scn, vehicle_id),
                                tlog, scn.mavlink.tlog_epoch_s * 1_000_000,
                                wanted=frozenset({"ODOMETRY", "HEARTBEAT"}),
                                keep=companion.KEEP | self.side.keep,
                                codec=VehicleCodec(vehicle_id, AUTOPILOT_COMPONENT,
                                                   scn.mavlink.vehicle_type), **signing)
        # CPF values for a ground station go to the vehicle, which forwards them (only
        # sent when the scenario has a GCS: they cost the lockstep path otherwise)
        self.to_vehicle_gcs = bool(scn.endpoints.gcs)
        self.mission = companion.lane_waypoints(
            self.node.cfg.lane, self.node.cfg.lane.centre.length,
            (scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg, scn.mavlink.origin_alt_m))
        self.timing = LockstepTime(vehicle_id, self.dt_us, autopilot_clock_address(scn, vehicle_id),
                                   router_clock_address(scn)) if mode == "lockstep" \
            else RealtimeTime(vehicle_id, self.dt_us, scn.run.vehicle_timeout_s)
        self.bus = VehicleLink(scn.endpoints.fleet, vehicle_id, router_endpoint(scn),
                               connect_timeout_s=CONNECT_S,
                               auth=node_auth(loaded, run_dir, f"vehicle-{vehicle_id}"))
        others = [v.id for v in scn.vehicles if v.id != vehicle_id]
        # the intake and the node's step, as in-process mode runs them (autopilot/step.py)
        self.intake = AutopilotStep(self.node, others, scn.max_gamma_rate_mps(),
                                    scn.path_length_m(), self.timing.kinds)
        self.filter = self.intake.filter
        self.rows = RowLog(run_dir, f"autopilot-{vehicle_id}")      # (tick, *telemetry)
        self.estimates = RowLog(run_dir, f"estimates-{vehicle_id}")  # (tick, j, own, other)
        self.arrived: list[GammaMessage | None] = []  # rx payloads not yet taken (None: dropped)
        self.taken = 0                                # rx payloads handed to ticks so far
        self.measurements: dict[int, Measurement] = {}
        self.last_k = -1                              # real time: the last tick run
        self.last_setpoint = b""
        self.counts = {"resends": 0, "ready_resends": 0, "skipped_ticks": 0,
                       "measurements_before_start": 0}
        self.vehicle_restarted = False   # real time: its measurements back at t = 0, disarmed
        self.vehicle_restarts = 0
        self.taking_back = False
        # lockstep: where the wall time went (waits for the router and for the plant, own work)
        self.time_split = {"release_s": 0.0, "measurement_s": 0.0, "compute_s": 0.0}

    # ---- inputs -----------------------------------------------------------------------

    def drain_bus(self, timeout_s: float) -> bool:
        payloads = self.bus.receive(timeout_s)
        now = self.timing.now_s(self.node.tick)
        for payload in payloads:
            msg = self.intake.payload(payload, now)
            ok = msg is not None
            if ok and msg.kind == STOP:   # real time's end (lockstep ends with END marks)
                if not self.stop_requested:
                    print(f"autopilot {self.vid}: the router ends the run (every target has "
                          "reached the end of the path)", flush=True)
                self.stop_requested = True
                continue
            if ok and msg.kind == CLOCK:   # real time: the mission time (comms/mission_time.py)
                self.timing.mission.on_clock(msg.gamma, msg.t_send, msg.ack_seq, time.time())
                continue
            if ok and msg.kind == LOST:
                print(f"autopilot {self.vid}: neighbour {msg.sender} lost (silent); coordinating "
                      "without it until it is heard again", flush=True)
            self.arrived.append(msg if ok else None)
        return bool(payloads)

    def drain_mavlink(self, timeout_s: float) -> bool:
        signals = self.port.signals(timeout_s)
        max_tick = self.timing.max_tick(self.intake)
        if max_tick is None:   # real time, before the mission epoch: nothing is used yet
            self.counts["measurements_before_start"] += sum(isinstance(s, Measurement)
                                                            for s in signals)
            return bool(signals)
        for s in signals:
            if isinstance(s, Measurement):
                if s.t_us == 0 and self.last_k > 0:   # the vehicle's clock back at t = 0
                    self.vehicle_restarted = joining.vehicle_disarmed(self) and not self.taking_back
                elif s.t_us > 0:
                    self.taking_back = False          # its clock set: t = 0 is news again
                self.intake.offer(s, max_tick, self.measurements)
        return bool(signals)

    def released(self, k: int) -> bool:
        """Lockstep: RELEASE(k) and every payload it counts are in."""
        n = self.timing.release_counts.get(k)
        return n is not None and self.taken + len(self.arrived) >= n

    def take_inbox(self, k: int | None) -> list[GammaMessage]:
        """The messages due by tick k: lockstep, as many as RELEASE(k) counts; real
        time, everything received."""
        n = self.timing.due_count(k, self.taken, len(self.arrived))
        batch, self.arrived = self.arrived[:n], self.arrived[n:]
        self.taken += n
        return [m for m in batch if m is not None]

    def resend_or_poll(self) -> bool:
        got = self.drain_mavlink(RESEND_S)
        if not got and self.last_setpoint:
            self.port.send(self.last_setpoint)
            self.counts["resends"] += 1
        return got

    # ---- the node's hooks (runtime/node.py) -------------------------------------------

    def connect(self) -> None:
        if not self.bus.wait_connected(CONNECT_S):
            raise Stalled(f"autopilot {self.vid}: router not reachable in {CONNECT_S:.0f} s")

    def start(self) -> None:
        self.bring_up()

    def begin_lockstep(self) -> None:
        """The fence first (the router starts this vehicle on it), then READY(0)."""
        self.timing.fence(self.bus)
        self.ready(0)

    def running(self, k: int) -> bool:
        return k < self.n_ticks and not (self.until_path_end and self.timing.ended(k))

    def due(self, k: int) -> bool:
        return (k in self.timing.release_counts and self.released(k) and k in self.measurements) \
            or (self.until_path_end and self.timing.ended(k))

    def awaiting(self, k: int) -> str:
        if k not in self.timing.release_counts:
            return f"RELEASE({k}) from the router"
        if not self.released(k):
            return f"the gamma messages released for tick {k}"
        return f"measurement {k} from the plant"

    def inputs(self, k: int) -> bool:
        """Lockstep, in order: the router's RELEASE(k) (on silence READY(k) again: a mark
        lost, or sent before the router's socket was bound), the payloads it counts, then
        measurement k (on silence the last setpoint again)."""
        t0 = time.perf_counter()
        if k not in self.timing.release_counts:
            got = self.timing.poll(k)
            if not got:
                if k == 0:
                    self.timing.fence(self.bus)   # a put before the router's subscription
                self.ready(k)                     # reached us is dropped
                self.counts["ready_resends"] += 1
            stage = "release_s"
        elif not self.released(k):
            got, stage = self.drain_bus(RESEND_READY_S), "release_s"
        else:
            got, stage = self.resend_or_poll(), "measurement_s"
        if k > 0:   # tick 0's wait for the router is the fleet's start-up
            self.time_split[stage] += time.perf_counter() - t0
        return got

    def begin_realtime(self) -> None:
        """The mission time, and the vehicle's clock set to it if need be (autopilot/joining.py)."""
        joining.begin_realtime(self)

    def join_mission(self) -> int:
        return joining.join_mission(self)

    def next_tick(self) -> int | None:
        """Real time: the newest measurement newer than the last tick's (older ones are
        skipped ticks, counted), with everything the bus has."""
        if self.last_k >= self.n_ticks - 1 or self.stop_requested:
            return None
        def poll() -> bool:
            got = self.drain_mavlink(0.5)
            if self.vehicle_restarted:
                joining.take_back_vehicle(self)
                return True
            return got
        self.wait("measurement from the plant",
                  lambda: any(t > self.last_k for t in self.measurements), poll)
        last = self.last_k
        k = max(self.measurements)
        self.measurements = {k: self.measurements[k]}
        self.drain_bus(0.0)
        self.counts["skipped_ticks"] += max(0, k - last - 1)
        self.last_k = k
        return k

    def step(self, k: int) -> None:
        t0 = time.perf_counter()
        self.tick(k, self.measurements.pop(k), self.take_inbox(k))
        self.time_split["compute_s"] += time.perf_counter() - t0

    def finish(self) -> None:
        self.timing.finish(self)

    def run_realtime(self) -> dict:
        """The profile's own loop where it has one (a stock boat's), else the base's."""
        return self.side.run_realtime(self) or super().run_realtime()

    def report(self, loop: dict | None, ended: str) -> None:
        if loop is not None:
            loop = dict(loop, **self.timing.loop_extra(self.time_split))
        stats = {"ended": ended, "broadcasts": self.node.broadcasts,
                 "counts": dict(self.counts, vehicle_restarts=self.vehicle_restarts),
                 "arrival_tick": self.intake.arrival,
                 "measurement_drops": self.intake.measurement_drops,
                 "loop_wall_s": (loop or {}).get("wall_s"),
                 "inbox_dropped": dict(self.filter.dropped), "inbox_accepted": self.filter.accepted,
                 "clock": self.timing.counters(),
                 "link": self.port.counters(), "loop": loop,
                 "bus": {"sent": self.bus.sent, "received": self.bus.received,
                         "dropped": dict(self.bus.dropped), "send_failures": self.bus.send_failures}}
        self.rows.close(stats)
        self.estimates.close({})

    def close(self) -> None:
        self.bus.close()
        self.port.close()
        self.timing.close()

    # ---- the tick and the vehicle -----------------------------------------------------

    def tick(self, k: int, meas: Measurement, inbox: list[GammaMessage], command: bool = True) -> None:
        """One control tick; ``command`` False (a stock vehicle handed over to a person):
        the node steps, its messages go out, no setpoint does."""
        self.port.now_us = meas.t_us
        if self.node.tick is None and k > 0:   # real time: joining a mission under way
            gamma = self.node.resume(meas, self.timing.last_seq())
            print(f"autopilot {self.vid}: joined at t = {k * self.dt_us * 1e-6:g} s with "
                  f"gamma = {gamma:.1f} m (the vehicle's place on its lane)", flush=True)
        sp, outbox, telemetry = self.intake.step(k, meas, inbox)
        codec = self.port.codec
        for msg in outbox:
            self.bus.send(encode(msg))
        self.ready(k + 1)  # the router's barrier is the longer path: release it first
        if command:
            self.last_setpoint = codec.encode_setpoint(sp, self.vid)
            self.port.send(self.last_setpoint)
        self.rows.append((k, *telemetry))
        self.estimates.extend((k, nb, own, other) for nb, own, other in self.node.estimates)
        if k % self.hb_every == 0:
            self.port.send(self.heartbeat_packet())
            joining.say_router_news(self, k)
        if k % self.tel_every == 0:
            out = self.port.send if self.to_vehicle_gcs else self.port.report
            for name, idx in NAMED_VALUES:
                out(codec.encode_named_float(meas.t_us, name, telemetry[idx]))
            out(codec.encode_named_float(meas.t_us, "bcasts", self.node.broadcasts))

    def ready(self, k: int) -> None:
        """Progress to the router (lockstep: READY on the clock; real time: on Zenoh);
        it says 1 + the arrival tick once the target has reached the path's end."""
        arrival = self.intake.arrival
        arrived = 0 if arrival is None or arrival >= k else arrival + 1
        self.timing.ready(self.bus, k, arrived)

    def heartbeat_packet(self) -> bytes:
        return self.port.codec.encode_heartbeat(self.mav_type, is_plant=False)

    def bring_up(self) -> None:
        """The profile's bring-up (autopilot/profiles/), each step confirmed by its ACK and
        re-sent on silence (autopilot/companion.py)."""
        t0 = time.monotonic()
        done = self.side.bring_up(self, lambda timeout_s: companion.BringUp(
            self, self.port.codec, timeout_s))
        print(f"autopilot {self.vid}: {done} in {time.monotonic() - t0:.2f} s", flush=True)

    def await_measurement(self, n: int) -> None:
        self.wait(f"final measurement {n}", lambda: n in self.measurements, self.resend_or_poll)

    def send_end_mark(self) -> None:
        """A fixed duration's end: the setpoint stamped t_n, which ends the plant's loop."""
        n = self.n_ticks
        self.port.now_us = n * self.dt_us
        self.port.send(self.port.codec.encode_setpoint(Setpoint(n * self.dt_us, 0.0, 0.0), self.vid))

    def shut_down_plant(self) -> None:
        """The end of a run until the path end: disarm the vehicle and ask it to shut
        down (ArduPilot refuses shutdown while armed), each confirmed by COMMAND_ACK and
        re-sent on silence (autopilot/companion.py)."""
        self.port.receiver.keep = companion.KEEP   # acks and texts are kept again
        up = companion.BringUp(self, self.port.codec, SHUTDOWN_S)
        up.command("disarming", CMD_ARM_DISARM, 0.0)
        try:
            up.command("shutdown", CMD_SHUTDOWN, 2.0)
        except Stalled as exc:   # its ACK may be lost with the vehicle gone: the harness
            print(f"autopilot {self.vid}: warning: {exc}", flush=True)   # sees the plant end
            return
        print(f"autopilot {self.vid}: end of the path: vehicle disarmed and shut down", flush=True)

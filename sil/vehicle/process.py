"""``cpf plant``: one vehicle's SIL plant as a process: hull, sensors and the vehicle's
own flight controller, answering over MAVLink (docs/design.md section 4).

The flight controller (sil/vehicle/flight_controller.py) boots disarmed in HOLD; the CPF
autopilot arms it and asks for GUIDED, as a companion computer does. It obeys only
GUIDED setpoints that pass the guard, holds on a failsafe, and serves commands,
parameters, the mission and telemetry on its links (sil/vehicle/server.py,
sil/vehicle/links.py): the companion link and, with ``endpoints.gcs``, a ground station.

The life cycle is the one every node shares (runtime/node.py); the vehicle's step is
sil/vehicle/step.py, the same in-process mode runs; what the profile changes is its face
(sil/vehicle/faces/).

Lockstep: integrate [t_k, t_k+1] when setpoint k arrives, then send measurement k+1
(truth row k is written then, so rows stop at the last tick integrated). The loop ends
on the autopilot's end-of-run setpoint (stamped t_n, a fixed duration) or on an
accepted shutdown (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, param1 2, refused while armed:
sil/vehicle/server.py), which ends a run until the path end.
A repeated or late setpoint never advances time twice: it gets the last measurement
again, and so does silence (a lost datagram is re-sent, not waited for). Real time:
a fixed-rate loop at the plant rate applies the newest accepted setpoint; its clock
starts at the autopilot's first setpoint. Companion telemetry (HEARTBEAT,
GLOBAL_POSITION_INT, ATTITUDE) goes out in sim time; the ground station's streams are
paced to the wall clock in every mode. Everything the companion link carries is logged
to ``mavlink/fc-<id>.tlog`` (sim time plus ``mavlink.tlog_epoch_s``), everything the
ground-station link carries to ``mavlink/gcs-<id>.tlog`` (the wall clock: the log a
ground station keeps, each message once, no companion traffic). Ground truth stays in this process and
goes to ``raw/plant-<id>.f64`` (runtime/node_io.py) for the metrics only.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from comms.build import uses_distance
from comms.link_signing import link_signing
from comms.mavlink_codec import PLANT_COMPONENT
from comms.mavlink_udp import TlogWriter, UdpEndpoint, source_address_for
from comms.mavlink_vehicle import VehicleCodec, parse_request, request_target
from comms.messages import encode_truth
from comms.zenoh_auth import node_auth
from comms.zenoh_bus import TruthPublisher
from runtime.clock import FixedRateLoop
from runtime.config import LoadedScenario
from runtime.endpoints import autopilot_address, gcs_address, plant_address, router_endpoint
from runtime.node import Node
from runtime.node_io import RowLog
from runtime.signals import Setpoint
from sil.vehicle import waits
from sil.vehicle.waits import RESEND_S
from sil.vehicle.build import flight_controller, plant_node
from sil.vehicle.faces import face_for
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.flight_controller import TELEMETRY_PARAMS
from sil.vehicle.links import FcLink
from sil.vehicle.server import VehicleServer
from sil.vehicle.step import VehicleStep
from sil.vehicle.telemetry import TelemetryMaker

GCS_POLL_S = 0.01  # lockstep: look at the ground-station link this often (wall clock)
FORWARD_S = 0.5    # companion NAMED_VALUE_FLOATs forwarded to the GCS at most this often


class PlantProcess(Node):
    def __init__(self, loaded: LoadedScenario, vehicle_id: int, run_dir, mode: str = "lockstep"):
        scn = loaded.scenario
        self.vid, self.run_dir = vehicle_id, run_dir
        self.name, self.ready_name = f"plant {vehicle_id}", f"plant-{vehicle_id}"
        self.node = plant_node(loaded, vehicle_id)
        self.period_s = self.node.dt            # real time: one plant step
        self.base_gains, self.base_params = self.node.gains, self.node.params
        self.fc = flight_controller(loaded, vehicle_id)
        self.dt_us = round(1e6 / scn.run.control_rate_hz)
        self.n_ticks = scn.run_ticks()   # the fixed duration's, or the cap's
        self.realtime_priority = scn.run.realtime_priority
        self.until_path_end = scn.until_path_end
        self.hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
        self.tel_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.telemetry_hz))
        vtype = scn.mavlink.vehicle_type
        self.boot_t0 = time.monotonic()          # the flight controller's boot clock
        profile = next(v for v in scn.vehicles if v.id == vehicle_id).profile
        self.face = face_for(profile)(scn.ardupilot, lambda: time.monotonic() - self.boot_t0)
        self.vehicle = VehicleStep(self.node, self.fc, self.face, self.dt_us,
                                   [(f.tick, f.kind) for f in scn.faults.measurements
                                    if f.vehicle == vehicle_id])
        stock = self.face.codec_stock
        (run_dir / "mavlink").mkdir(parents=True, exist_ok=True)
        self.tlog = TlogWriter(run_dir / "mavlink" / f"fc-{vehicle_id}.tlog",
                               scn.mavlink.tlog_epoch_s * 1_000_000)
        sim_us = lambda: self.node.t_us  # noqa: E731 - the companion tlog's clock
        self.gcs_tlog = None
        signing = link_signing(loaded, run_dir, vehicle_id)
        peer = autopilot_address(scn, vehicle_id)
        self.links = {"companion": FcLink(
            "companion", vehicle_id,
            UdpEndpoint(*plant_address(scn, vehicle_id), *peer, tap=self.tlog, tap_clock=sim_us),
            VehicleCodec(vehicle_id, PLANT_COMPONENT, vtype, stock), fixed_peer=peer,
            bridge=stock, gcs_systems=scn.gcs_systems(), **signing.get("companion", {}))}
        gcs = gcs_address(scn)
        if gcs is not None:
            self.gcs_tlog = TlogWriter(run_dir / "mavlink" / f"gcs-{vehicle_id}.tlog", 0)
            wall_us = lambda: round(time.time() * 1e6)  # noqa: E731 - UNIX time [s] -> [us]
            self.links["gcs"] = FcLink(
                "gcs", vehicle_id,
                # from the address that reaches the GCS (plant_host may be this boat's
                # loopback, which cannot send to a GCS on another host)
                UdpEndpoint(source_address_for(gcs[0]), 0, *gcs, tap=self.gcs_tlog,
                            tap_clock=wall_us),
                VehicleCodec(vehicle_id, PLANT_COMPONENT, vtype, stock), fixed_peer=gcs,
                gcs_systems=scn.gcs_systems(), **signing.get("gcs", {}))
        rates = {"companion": StreamRates(dict(self.face.companion_rates)),
                 "gcs": StreamRates({msg: self.fc.params.get(p) for p, msg in TELEMETRY_PARAMS.items()})}
        self.server = VehicleServer(self.fc, {n: link.codec for n, link in self.links.items()},
                                    {n: rates[n] for n in self.links}, on_params=self.apply_params,
                                    wall=time.monotonic)
        self.server.gate = self.face
        self.telemetry = TelemetryMaker(self.node, self.fc, scn, loaded.scenario.noise.position_m,
                                        self.face.telemetry_clock(self.boot_us))
        self.telemetry.gate = self.face      # SYS_STATUS's pre-arm check
        self.server.home_global = self.telemetry.home_global   # mission item 0
        self.truth = RowLog(run_dir, f"plant-{vehicle_id}")   # (tick, *true state)
        # distance-dependent delays: the router needs this plant's true position
        self.truth_pub = TruthPublisher(
            scn.endpoints.fleet, vehicle_id, router_endpoint(scn),
            auth=node_auth(loaded, run_dir, f"plant-{vehicle_id}")) if uses_distance(scn) else None
        self.pending: dict[int, Setpoint] = {}   # lockstep: setpoint k, once it came
        self.clock: FixedRateLoop | None = None  # real time: the plant-rate pacing
        self.rt_step = -1
        self.last_packet = b""
        self.last_gcs_poll = 0.0
        self.last_forward = 0.0
        self.shown_failsafe: str | None = None
        self.companion_heard = 0.0               # wall time of the companion's last HEARTBEAT
        self.counts = {"duplicate_setpoints": 0, "future_setpoints": 0, "resends": 0}

    # ---- wiring to the flight controller -------------------------------------------

    def now_s(self) -> float:
        return self.node.t_us * 1e-6

    def boot_us(self) -> int:
        return round((time.monotonic() - self.boot_t0) * 1e6)

    def apply_params(self) -> None:
        """Parameters -> plant (at the next step: a tick boundary in lockstep)."""
        tu, tr = self.fc.limits()
        self.node.gains = self.fc.gains(self.base_gains)
        self.node.params = dataclasses.replace(self.base_params, tau_u_max=tu, tau_r_max=tr)

    def serve(self, link: FcLink, timeout_s: float) -> list[Setpoint]:
        """Take what arrived on ``link``: requests answered, setpoints returned (the
        companion's only), heartbeats noted."""
        setpoints, messages = link.receive(timeout_s)
        now = self.now_s()
        if self.server.mission.expire(time.monotonic()) is not None:   # a silent upload
            link.drops["mission_upload_timeout"] += 1
        if link.companion_heartbeats:
            self.fc.state.on_companion_heartbeat(now)
            link.companion_heartbeats = 0
            self.companion_heard = time.monotonic()
        for msg in messages:
            target = request_target(msg)
            if target is not None and (target[0] not in (0, self.vid)
                                       or target[1] not in (0, PLANT_COMPONENT)):
                link.drops["not_for_this_vehicle"] += 1
                continue
            request = parse_request(msg)
            if request is None:
                link.drops["not_a_request"] += 1
                continue
            self.server.handle(link.name, request, (msg.get_srcSystem(), msg.get_srcComponent()), now)
        self.flush(link)
        return setpoints

    def flush(self, link: FcLink) -> None:
        for packet in self.server.take(link.name):
            link.send(packet)

    def poll_gcs(self, throttled: bool) -> None:
        """Ground-station link: requests, then the streams due. Stream rates run on the
        wall clock in every mode (a GCS is a person watching), the content is sim state;
        ``throttled`` (lockstep) looks at the link only every GCS_POLL_S."""
        link = self.links.get("gcs")
        if link is None:
            return
        now = time.monotonic()
        if throttled and now - self.last_gcs_poll < GCS_POLL_S:
            return
        self.last_gcs_poll = now
        for sp in self.serve(link, 0.0):
            link.drops["setpoint_from_non_companion"] += 1
        for packet in self.telemetry.packets(link.codec, self.server.rates["gcs"].due(now)
                                             + self.server.requested["gcs"]):
            link.send(packet)
        self.server.requested["gcs"].clear()
        if now - self.last_forward >= FORWARD_S and self.server.named_values:
            self.last_forward = now   # the companion's CPF values, newest of each name
            for value in self.server.named_values.values():
                link.send(link.codec.named_value(value))
            self.server.named_values.clear()

    def publish(self, k: int) -> None:
        """What the vehicle sends its companion at tick k (the face decides)."""
        self.face.publish(self, k)

    def after_checks(self) -> None:
        """What the vehicle's checks leave to say: the face's texts on every link, the
        flight controller's events, and the failsafe flag for the harness's display."""
        for text in self.vehicle.said:
            for name in self.links:
                self.server.say(name, "warning", text)
        self.vehicle.said.clear()
        if self.fc.state.failsafe != self.shown_failsafe:
            self.shown_failsafe = self.fc.state.failsafe
            flag = Path(self.run_dir) / "failsafe" / f"vehicle-{self.vid}"
            if self.shown_failsafe is None:
                flag.unlink(missing_ok=True)
            else:
                flag.parent.mkdir(exist_ok=True)
                flag.write_text(self.shown_failsafe)
        self.server.announce()

    def record(self) -> None:
        """Truth row of the current tick, and its position to the router if it needs it."""
        self.truth.append((self.node.t_us // self.dt_us, *self.node.truth))
        self.publish_position()

    def publish_position(self) -> None:
        if self.truth_pub is not None:
            x, y = self.node.truth[:2]
            self.truth_pub.send(encode_truth(self.node.t_us // self.dt_us, x, y))

    def shut_down(self) -> bool:
        """An accepted shutdown command (its ACK has been sent) ends the run."""
        return self.server.shutdown_at is not None

    # ---- lockstep hooks (runtime/node.py) -------------------------------------------

    def begin_lockstep(self) -> None:
        """Measurement 0 (and position 0 for the router), before any setpoint."""
        self.publish_position()
        self.publish(0)

    def running(self, k: int) -> bool:
        return k < self.n_ticks and self.server.shutdown_at is None

    def due(self, k: int) -> bool:
        return k in self.pending or self.server.shutdown_at is not None

    def awaiting(self, k: int) -> str:
        return f"setpoint for tick {k}"

    def inputs(self, k: int) -> bool:
        """Setpoint k from the companion (the ground station served meanwhile); on
        silence the last measurement again. True only for setpoint k: a repeated or
        early one is no progress (it is counted)."""
        self.poll_gcs(throttled=True)
        signals = self.serve(self.links["companion"], RESEND_S)
        if self.shut_down():
            return True
        if not signals:
            self.face.resend(self)
            return False
        got = False
        for sp in signals:
            tick = sp.t_us // self.dt_us
            if tick == k and k not in self.pending:
                self.pending[k] = sp
                got = True
            elif tick <= k:
                self.counts["duplicate_setpoints"] += 1
                self.links["companion"].send(self.last_packet)
            else:
                self.counts["future_setpoints"] += 1
        return got

    def step(self, k: int) -> None:
        """Tick k: the state at t_k to the truth rows, the vehicle's step over [t_k, t_k+1]
        (sil/vehicle/step.py), then measurement k+1."""
        self.truth.append((k, *self.node.truth))
        self.vehicle.control_tick(self.pending.pop(k))
        self.after_checks()
        if k + 1 < self.n_ticks:
            self.publish_position()
        self.publish(k + 1)

    def finish_lockstep(self) -> None:
        """After the last tick of a fixed duration: serve until the autopilot's end-of-run
        mark (a setpoint stamped t_n); a run until the path end ends on the shutdown."""
        n = self.n_ticks
        if not self.shut_down():
            self.wait(self.awaiting, self.due, self.inputs, n)
        self.say_shutdown()

    # ---- real-time hooks ------------------------------------------------------------

    def begin_realtime(self) -> None:
        """Measurement 0, then hold until the autopilot's first setpoint starts the clock."""
        self.publish(0)
        waits.first_setpoint(self)
        self.clock = FixedRateLoop(self.node.dt)
        self.clock.start()

    def next_tick(self) -> int | None:
        """The next plant step by the wall clock, with the setpoints that came since the
        last one applied."""
        if self.rt_step >= 0:
            self.clock.wait()
        if self.rt_step + 1 >= self.n_ticks * self.node.steps_per_tick:
            return None
        for sp in self.serve(self.links["companion"], 0.0):
            self.vehicle.accept(sp)
        self.poll_gcs(throttled=False)
        if self.shut_down():
            return None
        self.rt_step += 1
        return self.rt_step

    def realtime_step(self, s: int) -> None:
        """Plant step s: the vehicle's checks, the truth row at a tick's start, the
        dynamics over one plant step, the measurement at a tick's end."""
        spt = self.node.steps_per_tick
        self.vehicle.check()
        self.after_checks()
        if s % spt == 0:
            self.record()
        self.node.step(*self.vehicle.references())
        if (s + 1) % spt == 0:
            self.publish((s + 1) // spt)

    def finish_realtime(self) -> None:
        """A run until the path end that reached its cap: time stops, the links are
        served until the autopilot's shutdown (at most the stall time). A stock face
        (a Rover, which does not end with the run) serves its links until its companion
        has been quiet LINGER_S (at most LINGER_MAX_S): the autopilot puts it in its end
        mode then (autopilot/profiles/ardupilot.py ``end_mission``)."""
        if self.until_path_end and not self.shut_down():
            self.wait("shutdown from the autopilot", self.shut_down, self._serve_idle)
        elif self.face.codec_stock:
            waits.linger(self)
        self.say_shutdown()

    def _serve_idle(self) -> bool:
        self.poll_gcs(throttled=True)
        self.serve(self.links["companion"], RESEND_S)
        return False   # only the shutdown counts

    def say_shutdown(self) -> None:
        if self.shut_down():
            print(f"plant {self.vid}: shutdown at t = {self.server.shutdown_at:g} s", flush=True)

    # ---- the end ----------------------------------------------------------------------

    def report(self, loop: dict | None, ended: str) -> None:
        fc = self.fc
        if loop is not None:
            loop = dict(loop, sim_s=max(self.node.t_us, 1) * 1e-6)
        stats = {"ended": ended, "saturated_steps": self.node.saturated_steps, "steps": self.node.steps,
                 "counts": self.counts, "loop": loop,
                 "links": {n: link.counters() for n, link in self.links.items()},
                 "setpoint_drops": self.fc.drops,
                 "events": [e._asdict() for e in fc.state.events],
                 "param_changes": [c._asdict() for c in fc.params.changes],
                 "refused_commands": self.server.refused_commands,
                 "refusals": {k: dict(c) for k, c in self.server.refusals.items() if c}}
        self.truth.close(stats)

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        self.tlog.close()
        if self.gcs_tlog is not None:
            self.gcs_tlog.close()
        if self.truth_pub is not None:
            self.truth_pub.close()

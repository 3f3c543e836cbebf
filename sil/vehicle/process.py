"""``cpf plant``: one vehicle's SIL plant as a process: hull, sensors and the vehicle's
own flight controller, answering over MAVLink (docs/design.md section 4).

The flight controller (sil/vehicle/flight_controller.py) boots disarmed in HOLD; the CPF
autopilot arms it and asks for GUIDED, as a companion computer does. It obeys only
GUIDED setpoints that pass the guard, holds on a failsafe, and serves commands,
parameters, the mission and telemetry on its links (sil/vehicle/server.py,
sil/vehicle/links.py): the companion link and, with ``endpoints.gcs``, a ground station.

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
paced to the wall clock in every mode (its tlog keeps sim time). Everything both links
carry is logged to ``mavlink/fc-<id>.tlog``. Ground truth stays in this process and
goes to ``raw/plant-<id>.f64`` (runtime/node_io.py) for the metrics only.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from comms.build import uses_distance
from comms.mavlink_codec import PLANT_COMPONENT
from comms.mavlink_udp import TlogWriter, UdpEndpoint
from comms.mavlink_vehicle import VehicleCodec, parse_request, request_target
from comms.messages import encode_truth
from comms.zenoh_auth import node_auth
from comms.zenoh_bus import TruthPublisher
from runtime.clock import FixedRateLoop
from runtime.config import LoadedScenario
from runtime.endpoints import autopilot_address, gcs_address, plant_address, router_endpoint
from runtime.node_io import RowLog, Stalled, cpu_times
from runtime.process import Stopped, mark_ready, raise_priority, settle_heap
from runtime.signals import Setpoint
from sil.vehicle.ardupilot_face import TIMEOUT_TEXT, ArdupilotFace
from sil.vehicle.build import flight_controller, plant_node
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.flight_controller import TELEMETRY_PARAMS
from sil.vehicle.links import FcLink
from comms.link_signing import link_signing
from sil.vehicle.server import VehicleServer
from sil.vehicle.telemetry import TelemetryMaker

RESEND_S = 0.05   # re-send the last measurement after this much silence (lockstep)
STALL_S = 30.0    # give up after this long without progress
GCS_POLL_S = 0.01  # lockstep: look at the ground-station link this often (wall clock)
FORWARD_S = 0.5    # companion NAMED_VALUE_FLOATs forwarded to the GCS at most this often


class PlantProcess:
    def __init__(self, loaded: LoadedScenario, vehicle_id: int, run_dir, mode: str = "lockstep"):
        scn = loaded.scenario
        self.vid, self.run_dir, self.mode = vehicle_id, run_dir, mode
        self.node = plant_node(loaded, vehicle_id)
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
        stock = next(v for v in scn.vehicles if v.id == vehicle_id).profile == "ardupilot"
        self.face = ArdupilotFace(scn.ardupilot, lambda: time.monotonic() - self.boot_t0) \
            if stock else None
        (run_dir / "mavlink").mkdir(parents=True, exist_ok=True)
        self.tlog = TlogWriter(run_dir / "mavlink" / f"fc-{vehicle_id}.tlog",
                               scn.mavlink.tlog_epoch_s * 1_000_000)
        sim_us = lambda: self.node.t_us  # noqa: E731 - the tlogs' clock
        signing = link_signing(loaded, run_dir)
        peer = autopilot_address(scn, vehicle_id)
        self.links = {"companion": FcLink(
            "companion", vehicle_id,
            UdpEndpoint(*plant_address(scn, vehicle_id), *peer, tap=self.tlog, tap_clock=sim_us),
            VehicleCodec(vehicle_id, PLANT_COMPONENT, vtype, stock), fixed_peer=peer,
            **signing.get("companion", {}))}
        gcs = gcs_address(scn)
        if gcs is not None:
            self.links["gcs"] = FcLink(
                "gcs", vehicle_id,
                UdpEndpoint(scn.endpoints.plant_host, 0, *gcs, tap=self.tlog, tap_clock=sim_us),
                VehicleCodec(vehicle_id, PLANT_COMPONENT, vtype, stock), fixed_peer=gcs,
                **signing.get("gcs", {}))
        rates = {"companion": StreamRates({"HEARTBEAT": 1.0} if stock else {}),
                 "gcs": StreamRates({msg: self.fc.params.get(p) for p, msg in TELEMETRY_PARAMS.items()})}
        self.server = VehicleServer(self.fc, {n: link.codec for n, link in self.links.items()},
                                    {n: rates[n] for n in self.links}, on_params=self.apply_params,
                                    wall=time.monotonic)
        self.server.gate = self.face
        self.telemetry = TelemetryMaker(self.node, self.fc, scn, loaded.scenario.noise.position_m,
                                        self.boot_us if stock else None)
        self.truth = RowLog(run_dir, f"plant-{vehicle_id}")   # (tick, *true state)
        # distance-dependent delays: the router needs this plant's true position
        self.truth_pub = TruthPublisher(
            scn.endpoints.fleet, vehicle_id, router_endpoint(scn),
            auth=node_auth(loaded, run_dir, f"plant-{vehicle_id}")) if uses_distance(scn) else None
        self.last_packet = b""
        self.last_gcs_poll = 0.0
        self.last_resent_heartbeat = 0.0
        self.last_forward = 0.0
        self.shown_failsafe: str | None = None
        self.loaded_bring_up_s = scn.ardupilot.bring_up_timeout_s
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

    def accept(self, sp: Setpoint) -> None:
        face = self.face
        if face is not None:   # a Rover target: stamped on arrival, speed capped
            sp = face.target(sp, self.node.t_us, self.fc.params.get("WP_SPEED"))
        reason = self.fc.accept(sp, self.now_s())
        if reason is not None:
            self.fc.drops[reason] = self.fc.drops.get(reason, 0) + 1
        elif face is not None:
            face.on_target(self.now_s())

    def references(self) -> tuple[Setpoint, bool]:
        u, r, motors = self.fc.references()
        if self.face is not None and self.face.stopped:
            u, r = 0.0, 0.0     # Rover's GUIDED without targets: stop, stay in GUIDED
        return Setpoint(self.node.t_us, u, r), motors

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
        """Measurement k (and heartbeat / telemetry when due) to the autopilot."""
        link = self.links["companion"]
        codec = link.codec
        names = self.server.requested["companion"]
        if self.face is not None:   # no ODOMETRY: the streams the companion asked for
            names += self.server.rates["companion"].due(time.monotonic())
            for packet in self.telemetry.packets(codec, names):
                link.send(packet)
            names.clear()
            self.flush(link)
            return
        m = self.node.measurement()
        self.last_packet = codec.encode_measurement(m)
        link.send(self.last_packet)
        rates = self.server.rates["companion"]
        if rates.rates:   # streams the companion asked for (SET_MESSAGE_INTERVAL)
            names += rates.due(time.monotonic())
        if k % self.hb_every == 0:
            names.append("HEARTBEAT")
        if k % self.tel_every == 0:
            names += ["GLOBAL_POSITION_INT", "ATTITUDE"]
        if names:
            for packet in self.telemetry.packets(codec, names):
                link.send(packet)
            names.clear()
        self.flush(link)

    def resend(self) -> None:
        """Silence from the autopilot: measurement again, and a HEARTBEAT every wall
        second (a companion starting up waits for one before it commands anything)."""
        if self.face is not None:    # a stock boat streams what it was asked for, booted or not
            self.publish(0)
            return
        link = self.links["companion"]
        self.flush(link)
        link.send(self.last_packet)
        self.counts["resends"] += 1
        now = time.monotonic()
        if now - self.last_resent_heartbeat >= 1.0:
            self.last_resent_heartbeat = now
            for packet in self.telemetry.packets(link.codec, ["HEARTBEAT"]):
                link.send(packet)

    def check_failsafes(self) -> None:
        face = self.face
        if face is None:
            self.fc.state.check(self.now_s())
            if self.fc.state.failsafe != self.shown_failsafe:   # for the harness's display
                self.shown_failsafe = self.fc.state.failsafe
                flag = Path(self.run_dir) / "failsafe" / f"vehicle-{self.vid}"
                if self.shown_failsafe is None:
                    flag.unlink(missing_ok=True)
                else:
                    flag.parent.mkdir(exist_ok=True)
                    flag.write_text(self.shown_failsafe)
        elif face.timed_out(self.now_s(), self.fc.state.mode.name == "GUIDED"):
            for name in self.links:
                self.server.say(name, "warning", TIMEOUT_TEXT)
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
        """An accepted shutdown command ends the loop (its ACK has been sent)."""
        if self.server.shutdown_at is None:
            return False
        print(f"plant {self.vid}: shutdown at t = {self.server.shutdown_at:g} s", flush=True)
        return True

    # ---- loops ----------------------------------------------------------------------

    def run_lockstep(self) -> dict:
        cpu0 = cpu_times()
        try:
            self._lockstep()
        finally:
            cpu1 = cpu_times()
        return {"loop_cpu_s": cpu1["user_s"] + cpu1["sys_s"] - cpu0["user_s"] - cpu0["sys_s"]}

    def _lockstep(self) -> None:
        k = 0
        self.publish_position()
        self.publish(k)
        last_progress = time.monotonic()
        companion = self.links["companion"]
        while k <= self.n_ticks:
            self.poll_gcs(throttled=True)
            signals = self.serve(companion, RESEND_S)
            if self.shut_down():
                return
            if not signals:
                if time.monotonic() - last_progress > STALL_S:
                    raise Stalled(f"plant {self.vid}: no setpoint for tick {k} in {STALL_S:.0f} s")
                self.resend()
                continue
            for sp in signals:
                tick = sp.t_us // self.dt_us
                if tick == self.n_ticks and k == self.n_ticks:
                    return  # the autopilot's end-of-run mark
                if tick == k and k < self.n_ticks:
                    # a dropped setpoint still ends the tick: the vehicle keeps the last one
                    self.check_failsafes()
                    self.accept(sp)
                    self.truth.append((k, *self.node.truth))   # the state at t_k
                    self.node.advance(*self.references())
                    k += 1
                    last_progress = time.monotonic()
                    if k < self.n_ticks:
                        self.publish_position()
                    self.publish(k)
                elif tick < k:
                    self.counts["duplicate_setpoints"] += 1
                    companion.send(self.last_packet)
                else:
                    self.counts["future_setpoints"] += 1

    def run_realtime(self) -> dict:
        spt = self.node.steps_per_tick
        scheduling = raise_priority(self.realtime_priority, f"plant {self.vid}")
        loop = FixedRateLoop(self.node.dt)
        self.publish(0)
        self._first_setpoint()
        companion = self.links["companion"]
        loop.start()
        for step in range(self.n_ticks * spt):
            for sp in self.serve(companion, 0.0):
                self.accept(sp)
            self.poll_gcs(throttled=False)
            if self.shut_down():
                break
            self.check_failsafes()
            if step % spt == 0:
                self.record()
            setpoint, motors = self.references()
            self.node.step(setpoint, motors)
            if (step + 1) % spt == 0:
                self.publish((step + 1) // spt)
            loop.wait()
        wall = time.monotonic() - loop.t0
        stats = dict(loop.stats(), wall_s=wall, sim_s=max(self.node.t_us, 1) * 1e-6,
                     scheduling=scheduling)
        if self.until_path_end and self.server.shutdown_at is None:
            self._await_shutdown()   # the cap: the autopilot disarms and shuts it down
        return stats

    def _await_shutdown(self) -> None:
        """Real time, a run until the path end that reached its cap: time stops, the
        links are served until the autopilot's shutdown (at most STALL_S)."""
        t0 = time.monotonic()
        while not self.shut_down():
            if time.monotonic() - t0 > STALL_S:
                raise Stalled(f"plant {self.vid}: no shutdown from the autopilot in {STALL_S:.0f} s")
            self.poll_gcs(throttled=True)
            self.serve(self.links["companion"], RESEND_S)

    def _first_setpoint(self) -> None:
        """Real time starts when the autopilot sends its first setpoint (after arming
        and GUIDED): until then the vehicle holds at t = 0, serves its links and
        repeats measurement 0, so a slow-starting autopilot misses no tick."""
        t0 = time.monotonic()
        companion = self.links["companion"]
        limit = STALL_S + (self.loaded_bring_up_s if self.face is not None else 0.0)
        while time.monotonic() - t0 < limit:
            self.poll_gcs(throttled=True)
            setpoints = self.serve(companion, RESEND_S)
            if setpoints:
                for sp in setpoints:
                    self.accept(sp)
                return
            self.resend()
        raise Stalled(f"plant {self.vid}: no setpoint from the autopilot in {limit:.0f} s")

    def finish(self, loop_stats: dict | None) -> None:
        fc = self.fc
        stats = {"saturated_steps": self.node.saturated_steps, "steps": self.node.steps,
                 "counts": self.counts, "loop": loop_stats,
                 "links": {n: link.counters() for n, link in self.links.items()},
                 "setpoint_drops": self.fc.drops,
                 "events": [e._asdict() for e in fc.state.events],
                 "param_changes": [c._asdict() for c in fc.params.changes],
                 "refused_commands": self.server.refused_commands}
        self.truth.close(stats)

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        self.tlog.close()
        if self.truth_pub is not None:
            self.truth_pub.close()


def main(loaded: LoadedScenario, vehicle_id: int, mode: str, run_dir) -> int:
    proc = PlantProcess(loaded, vehicle_id, run_dir, mode)
    try:
        settle_heap()
        mark_ready(run_dir, f"plant-{vehicle_id}")
        loop_stats = proc.run_lockstep() if mode == "lockstep" else proc.run_realtime()
        proc.finish(loop_stats)
    except Stopped:
        proc.finish(None)   # what was recorded so far, for the harness to keep
        raise
    finally:
        proc.close()
    return 0

"""``cpf autopilot``: one vehicle's CPF autopilot as a process (companion computer).

Reads measurements over MAVLink from its plant (or a real vehicle), gamma messages
over Zenoh from the router; runs the node; sends setpoints over MAVLink and its
gamma messages over Zenoh. Lockstep (marks on UDP, comms/lockstep_clock.py): tick
k runs once the router's RELEASE(k, n), the first n payloads of the rx key (all that
is due by t_k) and measurement k are in hand; then READY(k+1, sent) tells the router
how many payloads this vehicle has put on its tx key by the end of tick k.
Real time: each new measurement (the plant's fixed-rate loop) drives a tick.

A run until the path end (docs/design.md section 5, "The end of a run"): every READY
says whether this vehicle's target has reached the end of the path; the router ends
the run with END(K+1) (lockstep) or a STOP message (real time), and the autopilot,
after its last tick, disarms the vehicle and asks it to shut down (MAVLink
COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 0, then MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
param1 2), each re-sent until acknowledged, within SHUTDOWN_S.
"""
from __future__ import annotations

import time
from collections import Counter

from autopilot import ardupilot, companion
from autopilot.build import autopilot_node
from autopilot.plausibility import AHEAD_TICKS, measurement_drop_reason
from comms import lockstep_clock
from comms.mavlink_codec import AUTOPILOT_COMPONENT, MAV_TYPES
from comms.mavlink_port import MavlinkPort
from comms.mavlink_udp import UdpEndpoint, resolved
from comms.link_signing import link_signing
from comms.mavlink_vehicle import CMD_ARM_DISARM, CMD_SHUTDOWN, VehicleCodec
from comms.messages import (ACK, LOST, READY, STATE, STOP, DecodeError, GammaMessage,
                            InboxFilter, decode, encode)
from comms.zenoh_auth import node_auth
from comms.zenoh_bus import VehicleLink
from runtime.config import LoadedScenario
from runtime.endpoints import (autopilot_address, autopilot_clock_address, plant_address,
                               router_clock_address, router_endpoint)
from runtime.node_io import RowLog, Stalled, cpu_times
from runtime.process import Stopped, mark_ready, raise_priority, settle_heap
from runtime.signals import Measurement, Setpoint

RESEND_S = 0.05        # re-send the last setpoint after this much silence from the plant
RESEND_READY_S = 0.2   # re-send READY after this much silence from the router
STALL_S = 30.0
CONNECT_S = 30.0
SHUTDOWN_S = 10.0      # disarm and shutdown at the end of a run until the path end, each
NAMED_VALUES = (("gamma", 0), ("v_tilde", 2), ("gamma_dot", 1))  # Telemetry indices


class AutopilotProcess:
    def __init__(self, loaded: LoadedScenario, vehicle_id: int, run_dir, mode: str = "lockstep"):
        scn = loaded.scenario
        self.vid, self.run_dir = vehicle_id, run_dir
        self.node = autopilot_node(loaded, vehicle_id)
        self.dt_us = self.node.cfg.dt_us
        self.n_ticks = scn.run_ticks()   # the fixed duration's, or the cap's
        self.realtime_priority = scn.run.realtime_priority
        self.until_path_end = scn.until_path_end
        self.path_length = scn.path_length_m()
        self.arrival: int | None = None   # the tick whose step took the target to the end
        self.end_tick: int | None = None  # lockstep: END(k) came (tick k is not run)
        self.stop_requested = False       # real time: the router's STOP came
        self.hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
        self.tel_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.telemetry_hz))
        self.mav_type = MAV_TYPES[scn.mavlink.vehicle_type]
        tlog = (run_dir / "mavlink" / f"vehicle-{vehicle_id}.tlog") if run_dir else None
        if tlog:
            tlog.parent.mkdir(parents=True, exist_ok=True)
        # the vehicle, not this companion, talks to a ground station (sil/vehicle/links.py)
        signing = link_signing(loaded, run_dir).get("companion", {})
        self.profile = next(v for v in scn.vehicles if v.id == vehicle_id).profile
        self.stock = ardupilot.StockState(
            (scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg), scn.ardupilot.state_max_age_s,
            scn.ardupilot.water_speed) if self.profile == "ardupilot" else None
        self.stock_cfg = scn.ardupilot
        self.needed_speed = scn.path.speed_mps * (1.0 + max(abs(v.lane_offset_m) for v in scn.vehicles)
                                                  / scn.path.turn_radius_m)  # outer lane on turns
        self.port = MavlinkPort(vehicle_id, AUTOPILOT_COMPONENT,
                                autopilot_address(scn, vehicle_id), plant_address(scn, vehicle_id),
                                tlog, scn.mavlink.tlog_epoch_s * 1_000_000,
                                wanted=frozenset({"ODOMETRY", "HEARTBEAT"}),
                                keep=companion.KEEP | (ardupilot.KEEP if self.stock else frozenset()),
                                codec=VehicleCodec(vehicle_id, AUTOPILOT_COMPONENT,
                                                   scn.mavlink.vehicle_type), **signing)
        # CPF values for a ground station go to the vehicle, which forwards them (only
        # sent when the scenario has a GCS: they cost the lockstep path otherwise)
        self.to_vehicle_gcs = bool(scn.endpoints.gcs)
        self.mission = companion.lane_waypoints(
            self.node.cfg.lane, self.node.cfg.lane.centre.length,
            (scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg, scn.mavlink.origin_alt_m))
        self.clock = UdpEndpoint(*autopilot_clock_address(scn, vehicle_id),
                                 *router_clock_address(scn)) if mode == "lockstep" else None
        self.router_clock = resolved(router_clock_address(scn))
        self.bus = VehicleLink(scn.endpoints.fleet, vehicle_id, router_endpoint(scn),
                               connect_timeout_s=CONNECT_S,
                               auth=node_auth(loaded, run_dir, f"vehicle-{vehicle_id}"))
        others = [v.id for v in scn.vehicles if v.id != vehicle_id]
        self.filter = InboxFilter(vehicle_id, others, self.node.cfg.gamma0, scn.max_gamma_rate_mps())
        self.rows = RowLog(run_dir, f"autopilot-{vehicle_id}")      # (tick, *telemetry)
        self.estimates = RowLog(run_dir, f"estimates-{vehicle_id}")  # (tick, j, own, other)
        self.arrived: list[GammaMessage | None] = []  # rx payloads not yet taken (None: dropped)
        self.taken = 0                                # rx payloads handed to ticks so far
        self.release_counts: dict[int, int] = {}      # tick -> rx payloads due by then (RELEASE)
        self.clock_rejected: Counter[str] = Counter()
        self.fences = 0                               # lockstep fences put on Zenoh
        self.measurements: dict[int, Measurement] = {}
        self.last_used: Measurement | None = None     # the measurement the last tick used
        self.last_used_wall = 0.0
        self.measurement_drops: dict[str, int] = {}   # autopilot/plausibility.py reasons
        self.last_setpoint = b""
        self.counts = {"resends": 0, "ready_resends": 0, "skipped_ticks": 0}

    def drain_bus(self, timeout_s: float) -> bool:
        payloads = self.bus.receive(timeout_s)
        # lockstep: every vehicle is within a tick of this one, so its clock is shared;
        # in real time each autopilot counts from its own start: no future-stamp check
        tick = self.node.tick
        now = None if self.clock is None else ((tick + 1) if tick is not None else 0) * self.dt_us * 1e-6
        for payload in payloads:
            msg = None
            try:
                msg = decode(payload)
            except DecodeError:
                self.filter.dropped["malformed"] += 1
            # STOP ends a real-time run; lockstep ends with the END clock mark
            if msg is not None and msg.kind not in ((STATE, ACK, LOST) if self.clock is not None
                                                    else (STATE, ACK, LOST, STOP)):
                self.filter.dropped["unexpected_kind"] += 1
                msg = None
            ok = msg is not None and self.filter.accept(msg, now)
            if ok and msg.kind == STOP:
                if not self.stop_requested:
                    print(f"autopilot {self.vid}: the router ends the run (every target has "
                          "reached the end of the path)", flush=True)
                self.stop_requested = True
                continue
            if ok and msg.kind == LOST:
                print(f"autopilot {self.vid}: neighbour {msg.sender} lost (silent); coordinating "
                      "without it until it is heard again", flush=True)
            self.arrived.append(msg if ok else None)
        return bool(payloads)

    def drain_clock(self, timeout_s: float, k: int) -> bool:
        """Take the router's marks; True if one came (junk is counted, and is no sign
        of the router: it must not hold back the re-sent READY nor the stall timer)."""
        got = False
        for datagram, address in self.clock.recv_from(timeout_s):
            if address != self.router_clock:   # marks count only from the router's socket
                self.clock_rejected["wrong_address"] += 1
                continue
            try:
                mark = lockstep_clock.decode_mark(datagram)
            except DecodeError as exc:
                self.clock_rejected[exc.reason] += 1
                continue
            if mark.kind == lockstep_clock.READY or mark.vehicle_id != self.vid:
                self.clock_rejected["not_for_this_vehicle"] += 1
            elif mark.kind == lockstep_clock.END:   # tick mark.tick is past the run's end
                self.end_tick = mark.tick if self.end_tick is None else min(self.end_tick, mark.tick)
                got = True
            else:
                got = True
                if mark.tick >= k:  # with lookahead, marks of later ticks come early
                    self.release_counts[mark.tick] = mark.count
        return got

    def released(self, k: int) -> bool:
        """RELEASE(k) and every payload it counts are in."""
        n = self.release_counts.get(k)
        return n is not None and self.taken + len(self.arrived) >= n

    def take_inbox(self, k: int | None) -> list[GammaMessage]:
        """Messages due by tick k (lockstep), or everything received (k None, real time)."""
        n = len(self.arrived) if k is None else self.release_counts.pop(k) - self.taken
        batch, self.arrived = self.arrived[:n], self.arrived[n:]
        self.taken += n
        return [m for m in batch if m is not None]

    def drain_mavlink(self, timeout_s: float) -> bool:
        signals = self.port.signals(timeout_s)
        last = self.last_used
        max_tick = (-1 if last is None else last.t_us // self.dt_us) + 1 + AHEAD_TICKS
        if self.clock is None and last is not None:   # real time: ticks pass on the wall clock
            max_tick += int((time.monotonic() - self.last_used_wall) / (self.dt_us * 1e-6))
        for s in signals:
            if isinstance(s, Measurement):
                tick = s.t_us // self.dt_us
                if tick in self.measurements or (last is not None and s == last):
                    continue          # the same measurement again (the plant re-sends)
                why = measurement_drop_reason(s, self.dt_us, last, max_tick)
                if why is None:
                    self.measurements[tick] = s
                else:
                    self.measurement_drops[why] = self.measurement_drops.get(why, 0) + 1
        return bool(signals)

    def tick(self, k: int, meas: Measurement, inbox: list[GammaMessage], command: bool = True) -> None:
        """One control tick; ``command`` False (a stock vehicle handed over to a person):
        the node steps, its messages go out, no setpoint does."""
        self.last_used, self.last_used_wall = meas, time.monotonic()
        self.port.now_us = meas.t_us
        sp, outbox, telemetry = self.node.step(meas, inbox)
        if self.arrival is None and self.node.gamma >= self.path_length:   # gamma(t_k+1)
            self.arrival = k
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
        if k % self.tel_every == 0:
            out = self.port.send if self.to_vehicle_gcs else self.port.report
            for name, idx in NAMED_VALUES:
                out(codec.encode_named_float(meas.t_us, name, telemetry[idx]))
            out(codec.encode_named_float(meas.t_us, "bcasts", self.node.broadcasts))

    def heartbeat_packet(self) -> bytes:
        return self.port.codec.encode_heartbeat(self.mav_type, is_plant=False)

    def bring_up(self) -> None:
        """Mission upload, arming, GUIDED (autopilot/companion.py); a stock ArduPilot boat:
        its state streams, EKF origin, arming and GUIDED, retried while it boots."""
        t0 = time.monotonic()
        if self.stock is not None:
            cfg = self.stock_cfg
            streams = ardupilot.STATE_STREAMS + ((ardupilot.VFR_HUD,) if cfg.water_speed == "measured" else ())
            wp_speed = companion.BringUp(self, self.port.codec, cfg.bring_up_timeout_s).run_stock(
                streams, cfg.stream_rate_hz)
            if wp_speed < self.needed_speed:
                print(f"autopilot {self.vid}: warning: WP_SPEED = {wp_speed:g} m/s caps the speed; "
                      f"the outer lane needs {self.needed_speed:.2f} m/s on turns", flush=True)
            print(f"autopilot {self.vid}: ArduPilot boat armed, GUIDED in "
                  f"{time.monotonic() - t0:.1f} s", flush=True)
            return
        companion.BringUp(self, self.port.codec, CONNECT_S).run(self.mission)
        self.port.receiver.keep = frozenset()   # started: acks and texts are no longer kept
        print(f"autopilot {self.vid}: mission uploaded ({len(self.mission)} items), armed, GUIDED "
              f"in {time.monotonic() - t0:.2f} s", flush=True)

    def ready(self, k: int) -> None:
        """Lockstep: READY(k, payloads sent) on the clock; real time: progress on Zenoh.
        Both say 1 + the arrival tick once the target has reached the path's end."""
        arrived = 0 if self.arrival is None or self.arrival >= k else self.arrival + 1
        if self.clock is not None:
            sent = self.bus.sent - self.fences   # gamma messages only
            mark = lockstep_clock.ClockMark(lockstep_clock.READY, self.vid, k, sent, arrived)
            self.clock.send(lockstep_clock.encode_mark(mark))
        else:
            self.bus.send(encode(GammaMessage(self.vid, k, k * self.dt_us * 1e-6, 0.0, READY,
                                              ack_seq=arrived)))

    def fence(self) -> None:
        """Lockstep fence on Zenoh (comms/lockstep_clock.py): the router starts this
        vehicle only once it has it, i.e. once this vehicle's subscription is known
        to the router and its puts are routed."""
        self.bus.send(encode(GammaMessage(self.vid, 0, 0.0, 0.0, READY)))
        self.fences += 1

    def wait(self, what: str, done, poll) -> None:
        last = time.monotonic()
        while not done():
            if poll():
                last = time.monotonic()
            elif time.monotonic() - last > STALL_S:
                raise Stalled(f"autopilot {self.vid}: no {what} in {STALL_S:.0f} s")

    def poll_release(self, k: int) -> bool:
        """Wait a little for the router's mark; on silence re-send READY(k) (a datagram
        sent before the router's socket was bound, or a lost mark)."""
        if self.drain_clock(RESEND_READY_S, k):
            return True
        if k == 0:
            self.fence()   # a put before the router's subscription reached us is dropped
        self.ready(k)
        self.counts["ready_resends"] += 1
        return False

    def resend_or_poll(self) -> bool:
        got = self.drain_mavlink(RESEND_S)
        if not got and self.last_setpoint:
            self.port.send(self.last_setpoint)
            self.counts["resends"] += 1
        return got

    def run_lockstep(self) -> dict:
        """Ticks in lockstep; returns where the wall time went (waits vs own work).
        ``wall_s`` counts from RELEASE(0): the wait before it (``start_barrier_s``) is
        the fleet's start-up, every vehicle's bring-up and Zenoh fence."""
        now = time.perf_counter
        cpu0 = cpu_times()
        t0 = t_start = now()
        waits = {"release_s": 0.0, "measurement_s": 0.0, "compute_s": 0.0}
        self.fence()
        self.ready(0)
        for k in range(self.n_ticks):
            a = now()
            self.wait(f"RELEASE({k}) from the router", lambda: k in self.release_counts
                      or self.ended(k), lambda: self.poll_release(k))
            if self.ended(k):   # END(k): tick k - 1 was the last
                break
            self.wait(f"the gamma messages released for tick {k}", lambda: self.released(k),
                      lambda: self.drain_bus(RESEND_READY_S))
            b = now()
            if k == 0:
                t_start = a = b
            self.wait(f"measurement {k} from the plant", lambda: k in self.measurements,
                      self.resend_or_poll)
            c = now()
            self.tick(k, self.measurements.pop(k), self.take_inbox(k))
            waits["release_s"] += b - a
            waits["measurement_s"] += c - b
            waits["compute_s"] += now() - c
        wall = now() - t_start
        cpu1 = cpu_times()
        if self.until_path_end:
            self.shut_down_plant()
        else:
            self.finish_plant()
        return {"wall_s": wall, "start_barrier_s": round(t_start - t0, 4),
                "loop_cpu_s": cpu1["user_s"] + cpu1["sys_s"] - cpu0["user_s"] - cpu0["sys_s"],
                **{k: round(v, 4) for k, v in waits.items()}}

    def finish_plant(self) -> None:
        """Wait for the final measurement, then send the end-of-run mark (tick n)."""
        n = self.n_ticks
        self.wait(f"final measurement {n}", lambda: n in self.measurements, self.resend_or_poll)
        self.port.now_us = n * self.dt_us
        self.port.send(self.port.codec.encode_setpoint(Setpoint(n * self.dt_us, 0.0, 0.0), self.vid))

    def ended(self, k: int) -> bool:
        """Lockstep, a run until the path end: END has come for a tick <= k."""
        return self.until_path_end and self.end_tick is not None and k >= self.end_tick

    def shut_down_plant(self) -> None:
        """The end of a run until the path end: once the plant has integrated the last
        tick (lockstep: its next measurement is in), disarm it and ask it to shut down
        (ArduPilot refuses shutdown while armed), each confirmed by COMMAND_ACK and
        re-sent on silence (autopilot/companion.py)."""
        if self.clock is not None and self.node.tick is not None:
            n = self.node.tick + 1
            self.wait(f"final measurement {n}", lambda: n in self.measurements, self.resend_or_poll)
        self.port.receiver.keep = companion.KEEP   # acks and texts are kept again
        up = companion.BringUp(self, self.port.codec, SHUTDOWN_S)
        up.command("disarming", CMD_ARM_DISARM, 0.0)
        try:
            up.command("shutdown", CMD_SHUTDOWN, 2.0)
        except Stalled as exc:   # its ACK may be lost with the vehicle gone: the harness
            print(f"autopilot {self.vid}: warning: {exc}", flush=True)   # sees the plant end
            return
        print(f"autopilot {self.vid}: end of the path: vehicle disarmed and shut down", flush=True)

    def run_realtime(self) -> dict:
        scheduling = raise_priority(self.realtime_priority, f"autopilot {self.vid}")
        intervals, last_k, t_last, t_first = [], -1, None, time.monotonic()
        while last_k < self.n_ticks - 1 and not self.stop_requested:
            self.wait("measurement from the plant", lambda: any(t > last_k for t in self.measurements),
                      lambda: self.drain_mavlink(0.5))
            k = max(self.measurements)
            meas = self.measurements[k]
            self.measurements.clear()
            self.drain_bus(0.0)
            now = time.monotonic()
            # tick 0 runs on measurement 0, which the plant repeats until the first
            # setpoint starts its clock: the interval from it is start-up, not jitter
            if t_last is not None and last_k >= 1:
                intervals.append(now - t_last)
            else:
                t_first = now
            t_last = now
            self.counts["skipped_ticks"] += max(0, k - last_k - 1)
            self.tick(k, meas, self.take_inbox(None))
            last_k = k
        if self.until_path_end:
            self.shut_down_plant()
        period = self.dt_us * 1e-6
        jitter = sorted(abs(x - period) for x in intervals) or [0.0]
        return {"wall_s": time.monotonic() - t_first,
                "loop_jitter_p99_ms": 1e3 * jitter[min(len(jitter) - 1, int(0.99 * len(jitter)))],
                "deadline_misses": sum(1 for x in intervals if x > 2 * period),
                "ticks": len(intervals) + 1, "scheduling": scheduling}

    def finish(self, loop_stats: dict | None) -> None:
        stats = {"broadcasts": self.node.broadcasts, "counts": self.counts,
                 "arrival_tick": self.arrival,
                 "measurement_drops": self.measurement_drops,
                 "loop_wall_s": (loop_stats or {}).get("wall_s"),
                 "inbox_dropped": dict(self.filter.dropped), "inbox_accepted": self.filter.accepted,
                 "clock": None if self.clock is None else {**self.clock.counters,
                                                           "rejected": dict(self.clock_rejected)},
                 "link": self.port.counters(), "loop": loop_stats,
                 "bus": {"sent": self.bus.sent, "received": self.bus.received,
                         "dropped": dict(self.bus.dropped)}}
        self.rows.close(stats)
        self.estimates.close({})

    def close(self) -> None:
        self.bus.close()
        self.port.close()
        if self.clock is not None:
            self.clock.close()


def main(loaded: LoadedScenario, vehicle_id: int, mode: str, run_dir) -> int:
    proc = AutopilotProcess(loaded, vehicle_id, run_dir, mode)
    try:
        if not proc.bus.wait_connected(CONNECT_S):
            raise Stalled(f"autopilot {vehicle_id}: router not reachable in {CONNECT_S:.0f} s")
        settle_heap()
        mark_ready(run_dir, f"autopilot-{vehicle_id}")
        proc.bring_up()
        if proc.stock is not None:
            loop_stats = ardupilot.run_stock(proc)
        else:
            loop_stats = proc.run_lockstep() if mode == "lockstep" else proc.run_realtime()
        proc.finish(loop_stats)
    except Stopped:
        proc.finish(None)   # what was recorded so far, for the harness to keep
        raise
    finally:
        proc.close()
    return 0

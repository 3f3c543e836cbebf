"""``cpf plant``: one vehicle's SIL plant as a process, answering over MAVLink.

Lockstep: integrate [t_k, t_k+1] when setpoint k arrives, then send measurement
k+1. A repeated or late setpoint never advances time twice: it gets the last
measurement again, and so does silence (a lost datagram is re-sent, not waited
for). Real time: a fixed-rate loop at the plant rate applies the newest setpoint;
its clock starts at the autopilot's first setpoint.
Either way, HEARTBEAT at ``mavlink.heartbeat_hz`` and GLOBAL_POSITION_INT +
ATTITUDE at ``mavlink.telemetry_hz`` go out in sim time; ground truth stays in
this process and goes to ``raw/plant-<id>.npy`` for the metrics only.
"""
from __future__ import annotations

import math
import time

from comms.mavlink_codec import MAV_TYPES, PLANT_COMPONENT
from comms.mavlink_port import MavlinkPort
from runtime.clock import FixedRateLoop
from runtime.config import LoadedScenario
from comms.build import uses_distance
from comms.messages import encode_truth
from comms.zenoh_bus import TruthPublisher
from runtime.endpoints import autopilot_address, gcs_address, plant_address, router_endpoint
from runtime.node_io import Stalled, cpu_times, write_rows
from runtime.process import mark_ready
from runtime.signals import Setpoint
from sil.build import plant_node

RESEND_S = 0.05   # re-send the last measurement after this much silence (lockstep)
STALL_S = 30.0    # give up after this long without progress


class PlantProcess:
    def __init__(self, loaded: LoadedScenario, vehicle_id: int, run_dir):
        scn = loaded.scenario
        self.vid, self.run_dir = vehicle_id, run_dir
        self.node = plant_node(loaded, vehicle_id)
        self.dt_us = round(1e6 / scn.run.control_rate_hz)
        self.n_ticks = round(scn.run.duration_s * 1e6 / self.dt_us)
        self.hb_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.heartbeat_hz))
        self.tel_every = max(1, round(scn.run.control_rate_hz / scn.mavlink.telemetry_hz))
        self.mav_type = MAV_TYPES[scn.mavlink.vehicle_type]
        self.origin = (scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg,
                       scn.mavlink.origin_alt_m)
        self.port = MavlinkPort(vehicle_id, PLANT_COMPONENT, plant_address(scn, vehicle_id),
                                autopilot_address(scn, vehicle_id), gcs=gcs_address(scn),
                                wanted=frozenset({"SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT",
                                                  "COMMAND_LONG"}))
        self.truth: list[tuple] = []
        # distance-dependent delays: the router needs this plant's true position
        self.truth_pub = TruthPublisher(scn.endpoints.fleet, vehicle_id, router_endpoint(scn)) \
            if uses_distance(scn) else None
        self.last_packet = b""
        self.counts = {"duplicate_setpoints": 0, "future_setpoints": 0, "resends": 0}

    def publish(self, k: int) -> None:
        """Measurement k (and heartbeat / telemetry when due) to the autopilot."""
        m = self.node.measurement()
        self.last_packet = self.port.codec.encode_measurement(m)
        self.port.send(self.last_packet)
        codec = self.port.codec
        if k % self.hb_every == 0:
            self.port.send(codec.encode_heartbeat(self.mav_type, is_plant=True))
        if k % self.tel_every == 0:
            x, y, psi, u, v, r = self.node.truth
            # ground velocity: the navigation solution's, from measured pose and surge
            vn, ve = m.surge_mps * math.cos(m.heading_rad), m.surge_mps * math.sin(m.heading_rad)
            self.port.send(codec.encode_global_position(m.t_us, m.x_m, m.y_m, m.heading_rad,
                                                        vn, ve, *self.origin))
            self.port.send(codec.encode_attitude(m.t_us, m.heading_rad, m.yaw_rate_rps))

    def record(self) -> None:
        tick = self.node.t_us // self.dt_us
        self.truth.append((tick, *self.node.truth))
        if self.truth_pub is not None:
            x, y = self.node.truth[:2]
            self.truth_pub.send(encode_truth(tick, x, y))

    def run_lockstep(self) -> dict:
        cpu0 = cpu_times()
        try:
            self._lockstep()
        finally:
            cpu1 = cpu_times()
        return {"loop_cpu_s": cpu1["user_s"] + cpu1["sys_s"] - cpu0["user_s"] - cpu0["sys_s"]}

    def _lockstep(self) -> None:
        k = 0
        self.record()
        self.publish(k)
        last_progress = time.monotonic()
        while k <= self.n_ticks:
            signals = [s for s in self.port.signals(RESEND_S) if isinstance(s, Setpoint)]
            if not signals:
                if time.monotonic() - last_progress > STALL_S:
                    raise Stalled(f"plant {self.vid}: no setpoint for tick {k} in {STALL_S:.0f} s")
                self.port.send(self.last_packet)
                self.counts["resends"] += 1
                continue
            for sp in signals:
                tick = sp.t_us // self.dt_us
                if tick == self.n_ticks and k == self.n_ticks:
                    return  # the autopilot's end-of-run mark
                if tick == k and k < self.n_ticks:
                    self.node.advance(sp)
                    k += 1
                    last_progress = time.monotonic()
                    if k < self.n_ticks:
                        self.record()
                    self.publish(k)
                elif tick < k:
                    self.counts["duplicate_setpoints"] += 1
                    self.port.send(self.last_packet)
                else:
                    self.counts["future_setpoints"] += 1

    def run_realtime(self) -> dict:
        spt = self.node.steps_per_tick
        loop = FixedRateLoop(self.node.dt)
        self.publish(0)
        setpoint = self._first_setpoint()
        loop.start()
        for step in range(self.n_ticks * spt):
            for sp in self.port.signals(0.0):
                if isinstance(sp, Setpoint) and sp.t_us >= setpoint.t_us:
                    setpoint = sp
            if step % spt == 0:
                self.record()
            self.node.step(setpoint)
            if (step + 1) % spt == 0:
                self.publish((step + 1) // spt)
            loop.wait()
        wall = time.monotonic() - loop.t0
        return dict(loop.stats(), wall_s=wall, sim_s=self.n_ticks * self.dt_us * 1e-6)

    def _first_setpoint(self) -> Setpoint:
        """Real time starts when the autopilot answers measurement 0 (as guided mode
        engages when the companion computer commands it): until then the vehicle
        holds at t = 0 and repeats measurement 0, so a slow-starting autopilot
        misses no tick."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < STALL_S:
            setpoints = [s for s in self.port.signals(RESEND_S) if isinstance(s, Setpoint)]
            if setpoints:
                return setpoints[-1]
            self.port.send(self.last_packet)
            self.counts["resends"] += 1
        raise Stalled(f"plant {self.vid}: no setpoint from the autopilot in {STALL_S:.0f} s")

    def finish(self, loop_stats: dict | None) -> None:
        stats = {"saturated_steps": self.node.saturated_steps, "steps": self.node.steps,
                 "counts": self.counts, "link": self.port.counters(), "loop": loop_stats}
        write_rows(self.run_dir, f"plant-{self.vid}", self.truth, stats)


def main(loaded: LoadedScenario, vehicle_id: int, mode: str, run_dir) -> int:
    proc = PlantProcess(loaded, vehicle_id, run_dir)
    try:
        mark_ready(run_dir, f"plant-{vehicle_id}")
        loop_stats = proc.run_lockstep() if mode == "lockstep" else proc.run_realtime()
        proc.finish(loop_stats)
    finally:
        proc.port.close()
        if proc.truth_pub is not None:
            proc.truth_pub.close()
    return 0

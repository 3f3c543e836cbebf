"""Driving a stock ArduPilot Rover boat (vehicle profile "ardupilot").

A profile says how to arm, which modes, which messages carry the state, which rates
to request and which clock the stamps are on. Our plant's profile ("sil") is the
ODOMETRY-in-sim-time one in autopilot/process.py; for ArduPilot Rover, from its
documented behaviour:

- arm with MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1) and enter GUIDED (custom mode
  15) with MAV_CMD_DO_SET_MODE (param1 = 1, custom mode enabled); both are refused for
  a while after boot (arming checks, EKF not yet using GPS): retried with back-off,
  the vehicle's STATUSTEXT reasons reported, a clear error at the time limit;
- no ODOMETRY: LOCAL_POSITION_NED (x, y, vx, vy about the EKF origin), ATTITUDE (yaw,
  yaw rate), GLOBAL_POSITION_INT and GPS_GLOBAL_ORIGIN, asked for with
  MAV_CMD_SET_MESSAGE_INTERVAL; the EKF origin is placed against the scenario's
  geodetic origin (they differ in general);
- stamps are on the vehicle's boot clock: the autopilot runs on the wall clock, takes
  the newest state at each tick and checks its age;
- in GUIDED a body-frame SET_POSITION_TARGET_LOCAL_NED (mask 1511) is a speed and a
  turn rate, capped at WP_SPEED; Rover stops after 3 s without a target, so setpoints
  stream at the control rate.

Surge through the water: ``water_speed = "measured"`` takes VFR_HUD.airspeed (a boat
with a water-speed sensor), "estimate" the heading projection of the ground velocity
minus the current estimate (autopilot/core/observer.py:surge_from_ground_velocity),
"model" (the default) has the node predict it from its own speed command with the
boat's identified response (autopilot/core/surge_model.py; docs/observers.md, "Without
a water-speed sensor"). The measurement then still carries the "estimate" value: the
node starts its model from it and uses it while it does not command the boat (it says
so in ``node.commanding``: a person has the boat, or it is not in GUIDED).

Handover (a person switches the vehicle out of GUIDED, to HOLD or MANUAL, on a GCS):
the autopilot stops commanding at once and says so (STATUSTEXT, NAMED_VALUE_FLOAT
``cpf_cmd`` = 0, its log). Its coordination state keeps running on the vehicle's
real state (observer, gamma, the coordinator and its messages), so the fleet keeps
its formation with the held vehicle (Strategy II's targets wait for it). It resumes
commanding only when the vehicle is back in GUIDED by the operator's hand: the
autopilot never takes GUIDED back itself. State older than ``state_max_age_s``:
the same stop (Rover's own 3 s timeout then stops the boat), resumed when fresh
state returns; the node does not step on stale state.
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple

from autopilot import companion
from autopilot.core.observer import surge_from_ground_velocity
from autopilot.plausibility import MAX_RANGE_M, MAX_SPEED_MPS, MAX_YAW_RATE_RPS
from autopilot.profiles.stream_rate import StreamRate
from comms.mavlink_codec import PLANT_COMPONENT, local_from_global
from comms.mavlink_modes import FIRMWARE_MODES
from comms.mavlink_vehicle import CMD_DO_SET_MODE, CUSTOM_MODES, MODE_FLAG_ARMED, STREAM_NUMBERS
from runtime.clock import FixedRateLoop
from runtime.node_io import Stalled
from runtime.signals import Measurement

GUIDED_MODE = CUSTOM_MODES["surface_boat"]["GUIDED"]          # Rover: 15
STATE_STREAMS = tuple(STREAM_NUMBERS[n] for n in (
    "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN"))
VFR_HUD = STREAM_NUMBERS["VFR_HUD"]
# plausibility of a stock vehicle's state: the envelope every measurement is held to
# (autopilot/plausibility.py); anything beyond is dropped and counted. MAX_RANGE_M also
# bounds the EKF origin's distance from the scenario's.
KEEP = frozenset({"COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE", "LOCAL_POSITION_NED", "ATTITUDE",
                  "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "VFR_HUD"})


class Fresh(NamedTuple):
    msg: object
    arrived_s: float      # wall clock [s] of its arrival


class StockState:
    """The newest state a stock vehicle reported, turned into a Measurement."""

    def __init__(self, scenario_origin: tuple[float, float], max_age_s: float, water_speed: str):
        self.origin = scenario_origin
        self.max_age_s, self.water_speed = max_age_s, water_speed
        self.newest: dict[str, Fresh] = {}
        self.ekf_origin_xy: tuple[float, float] | None = None   # in the scenario frame [m]
        self.rejected: dict[str, int] = {}    # implausible messages dropped, per type

    def on_message(self, msg, now_s: float) -> None:
        """Keep the newest plausible state message; drop (and count) anything else."""
        kind = msg.get_type()
        if kind not in ("LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "GPS_GLOBAL_ORIGIN"):
            return
        if not _plausible(kind, msg):
            self.rejected[kind] = self.rejected.get(kind, 0) + 1
            return
        if kind == "GPS_GLOBAL_ORIGIN":
            xy = local_from_global(msg.latitude, msg.longitude, *self.origin)
            if math.hypot(*xy) > MAX_RANGE_M:
                self.rejected[kind] = self.rejected.get(kind, 0) + 1
                return
            self.ekf_origin_xy = xy
        self.newest[kind] = Fresh(msg, now_s)

    def why_not(self, now_s: float) -> tuple[str, str] | None:
        """(kind, text) of why no measurement can be made now; None: it can."""
        if self.ekf_origin_xy is None:
            return "origin", "no GPS_GLOBAL_ORIGIN"
        kinds = ("LOCAL_POSITION_NED", "ATTITUDE") + (("VFR_HUD",) if self.water_speed == "measured" else ())
        for kind in kinds:
            fresh = self.newest.get(kind)
            if fresh is None:
                return kind, f"no {kind}"
            if now_s - fresh.arrived_s > self.max_age_s:
                return kind, f"{kind} {now_s - fresh.arrived_s:.1f} s old"
        return None

    def measurement(self, t_us: int, vc_hat: tuple[float, float]) -> Measurement:
        """Scenario-frame pose, surge through the water and yaw rate (call when
        ``why_not`` is None). ``vc_hat``: the observer's current estimate (N, E) [m/s].
        The surge is VFR_HUD's ("measured") or the ground velocity's heading projection
        less the current estimate ("estimate", and "model", whose node predicts its own
        surge and takes this one only to start from and while not commanding)."""
        lpn = self.newest["LOCAL_POSITION_NED"].msg
        att = self.newest["ATTITUDE"].msg
        ox, oy = self.ekf_origin_xy
        psi = att.yaw
        if self.water_speed == "measured":
            surge = self.newest["VFR_HUD"].msg.airspeed
        else:
            surge = surge_from_ground_velocity(lpn.vx, lpn.vy, psi, *vc_hat)
        out = Measurement(t_us, ox + lpn.x, oy + lpn.y, psi, surge, att.yawspeed)
        if not all(math.isfinite(v) for v in out[1:]):
            raise ValueError("non-finite state from the vehicle")
        return out


def _plausible(kind: str, m) -> bool:
    if kind == "LOCAL_POSITION_NED":
        values, limits = (m.x, m.y, m.vx, m.vy), (MAX_RANGE_M,) * 2 + (MAX_SPEED_MPS,) * 2
    elif kind == "ATTITUDE":
        values, limits = (m.yaw, m.yawspeed), (math.pi + 1e-3, MAX_YAW_RATE_RPS)
    elif kind == "VFR_HUD":
        values, limits = (m.airspeed,), (MAX_SPEED_MPS,)
    else:   # GPS_GLOBAL_ORIGIN [deg * 1e7]
        values, limits = (m.latitude, m.longitude), (900_000_000, 1_800_000_000)
    return all(math.isfinite(v) and abs(v) <= lim for v, lim in zip(values, limits))


def run_stock(proc) -> dict:
    """The fixed-rate loop on the wall clock (an AutopilotProcess ``proc``): each tick
    takes the newest state and commands unless the vehicle is out of GUIDED (handover)
    or its state is stale; see the module docstring for the rules."""
    dt_s = proc.dt_us * 1e-6
    loop = FixedRateLoop(dt_s)
    port, codec = proc.port, proc.port.codec
    paused: str | None = None            # the kind of reason commanding is stopped for
    pauses: list[tuple[float, str]] = []
    vehicle_hb = None                     # the vehicle's own (component 1) last HEARTBEAT
    rate = StreamRate("LOCAL_POSITION_NED", proc.side.cfg.stream_rate_hz, time.monotonic())
    k0 = proc.join_mission()              # tick k at the mission epoch + k dt
    loop.start(max(0.0, time.time() - proc.timing.mission.epoch) - k0 * dt_s, k0)
    for k in range(k0, proc.n_ticks):
        if proc.stop_requested:   # the router's STOP (a run until the path end): the boat
            break                 # is left armed in GUIDED; Rover stops 3 s after the last target
        proc.drain_mavlink(0.0)
        now = time.monotonic()
        for msg in port.receiver.inbox:
            proc.stock.on_message(msg, now)
            rate.on_message(msg.get_type(), now)
        port.receiver.inbox = []
        if (news := rate.news(now)) is not None:   # a bridge may have changed the rate
            ArdupilotSide.say(proc, "warning" if rate.short else "info", news)
        proc.drain_bus(0.0)
        hb = port.receiver.last_heartbeat
        if hb is not None and hb.component_id == PLANT_COMPONENT:
            vehicle_hb = hb
        guided = vehicle_hb is not None and vehicle_hb.custom_mode == GUIDED_MODE \
            and bool(vehicle_hb.base_mode & MODE_FLAG_ARMED)
        why = proc.stock.why_not(now)
        reason = why or (None if guided else ("mode", "vehicle not in GUIDED (operator)"))
        if (reason and reason[0]) != paused:
            state = f"stopped commanding: {reason[1]}" if reason else "commanding again"
            print(f"autopilot {proc.vid}: {state}", flush=True)
            for packet in codec.statustext("warning" if reason else "info", f"CPF {state}"):
                port.send(packet)
            port.send(codec.encode_named_float(k * proc.dt_us, "cpf_cmd", 0.0 if reason else 1.0))
            pauses.append((k * dt_s, reason[1] if reason else ""))
            paused = reason and reason[0]
        if why is None:
            est = proc.node.est
            vc_hat = (est[2], est[3]) if est is not None else (0.0, 0.0)
            meas = proc.stock.measurement(k * proc.dt_us, vc_hat)
            proc.node.commanding = guided     # the surge model runs on setpoints sent
            proc.tick(k, meas, proc.take_inbox(None), command=guided)
        else:
            proc.ready(k + 1)      # the router counts this vehicle's progress all the same
            if k % proc.hb_every == 0:
                port.send(proc.heartbeat_packet())
        loop.wait()
    proc.side.end_mission(proc)
    return dict(loop.stats(), wall_s=time.monotonic() - loop.t0, pauses=pauses,
                state_rejected=proc.stock.rejected, state_rate_hz=rate.rates)


# ArduPilot Rover's custom modes a run may end in: their numbers from Rover's mode list
END_MODES = {name: number for number, name in FIRMWARE_MODES["surface_boat"].items()
             if name in ("HOLD", "LOITER", "RTL", "SMART_RTL")}
END_S = 5.0     # the end mode's COMMAND_ACK must come within this (re-sent on silence)


class ArdupilotSide:
    """The autopilot's side of profile "ardupilot" (autopilot/profiles/__init__.py): the
    boat's state kept from its streams, its bring-up, and the loop above."""

    def __init__(self, scn):
        self.state = StockState((scn.mavlink.origin_lat_deg, scn.mavlink.origin_lon_deg),
                                scn.ardupilot.state_max_age_s, scn.ardupilot.water_speed)
        self.cfg = scn.ardupilot
        self.keep = KEEP   # the state messages, kept from the port's receiver
        # the speed the outer lane needs on turns, against the boat's WP_SPEED
        self.needed_speed = scn.path.speed_mps * (1.0 + max(abs(v.lane_offset_m) for v in scn.vehicles)
                                                  / scn.path.turn_radius_m)

    def bring_up(self, proc, bring_up) -> str:
        """Its state streams, EKF origin, arming and GUIDED, retried while it boots
        (``bring_up``: an autopilot/companion.py BringUp); what to say it took."""
        streams = STATE_STREAMS + ((VFR_HUD,) if self.cfg.water_speed == "measured" else ())
        wp_speed = bring_up(self.cfg.bring_up_timeout_s).run_stock(streams, self.cfg.stream_rate_hz)
        if wp_speed < self.needed_speed:
            print(f"autopilot {proc.vid}: warning: WP_SPEED = {wp_speed:g} m/s caps the speed; "
                  f"the outer lane needs {self.needed_speed:.2f} m/s on turns", flush=True)
        return "ArduPilot boat armed, GUIDED"

    def run_realtime(self, proc) -> dict:
        return run_stock(proc)

    def end_mission(self, proc) -> None:
        """The end of a run: the boat in ``[ardupilot] end_mode`` (HOLD unless the
        scenario says otherwise; a mode the firmware refuses falls back to HOLD), the
        operator told (STATUSTEXT, this log). It stays armed: the operator takes over."""
        mode = self.cfg.end_mode
        if mode == "GUIDED":
            self.say(proc, "info", "mission ended: left in GUIDED (it stops 3 s after the last target)")
            return
        proc.port.receiver.keep = proc.port.receiver.keep | companion.KEEP   # acks and texts
        for name in dict.fromkeys((mode, "HOLD")):
            try:
                companion.BringUp(proc, proc.port.codec, END_S).command(
                    f"end mode {name}", CMD_DO_SET_MODE, 1.0, float(END_MODES[name]))
            except Stalled as exc:   # refused (not in this firmware) or no answer
                print(f"autopilot {proc.vid}: {exc}", flush=True)
                continue
            self.say(proc, "info", f"mission ended: {name}")
            return
        self.say(proc, "warning", "mission ended: no end mode accepted, still GUIDED")

    @staticmethod
    def say(proc, severity: str, text: str) -> None:
        print(f"autopilot {proc.vid}: {text}", flush=True)
        for packet in proc.port.codec.statustext(severity, f"CPF {text}"):
            proc.port.send(packet)

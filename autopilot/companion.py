"""What a companion computer does before it commands its vehicle (docs/design.md section 4):
wait for the vehicle's HEARTBEAT, upload the vehicle's lane as its mission (so a
ground station's map draws every path), arm (MAV_CMD_COMPONENT_ARM_DISARM) and ask
for GUIDED (MAV_CMD_DO_SET_MODE), each confirmed by the vehicle's answer and sent
again on silence. A refusal is reported with the vehicle's STATUSTEXT reason: the text
that belongs to it (``reason``: sent since the refused attempt, by content the
command's (an arming check's "Arm"/"PreArm", a mode's "mode"), else the gravest
newest), long ones whole (comms/statustext.py); no answer within the time limit is an
error naming the step.
"""
from __future__ import annotations

import time

from comms.mavlink_codec import PLANT_COMPONENT
from comms.statustext import TextAssembler
from comms.mavlink_vehicle import (CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_SET_MESSAGE_INTERVAL,
                                   MODE_FLAG_CUSTOM, RESULTS, global_from_local, text_chunk)
from runtime.node_io import Stalled

RETRY_S = 0.5
CONNECT_S = 30.0      # the bring-up of our own vehicle, each step, must succeed within this
LANE_STEP_M = 10.0     # mission waypoints along the lane every this many metres of centre lane
KEEP = frozenset({"COMMAND_ACK", "STATUSTEXT", "MISSION_REQUEST_INT", "MISSION_REQUEST",
                  "MISSION_ACK"})
# words a vehicle's text about a command's refusal contains (ArduPilot's wording)
REASON_WORDS = {CMD_ARM_DISARM: ("Arm", "PreArm", "arm"), CMD_DO_SET_MODE: ("mode", "Mode")}
WARNING = 4   # MAV_SEVERITY_WARNING: this and lower numbers are warnings and errors


def lane_waypoints(lane, length_m: float, origin) -> list[tuple[int, int, float]]:
    """The mission to upload, as (lat_e7, lon_e7, alt_m) items: item 0 the home's slot
    (the origin; an ArduPilot vehicle, as ours says it is, keeps its own home there:
    sil/vehicle/mission_service.py), then the lane, a waypoint every LANE_STEP_M of
    centre lane."""
    n = max(1, int(length_m // LANE_STEP_M))
    out = [(round(origin[0] * 1e7), round(origin[1] * 1e7), origin[2])]   # [deg] -> [deg * 1e7]
    for k in range(n + 1):
        x, y, _, _ = lane.point_and_derivative(min(length_m, k * LANE_STEP_M))
        lat, lon = global_from_local(x, y, origin[0], origin[1])
        out.append((round(lat * 1e7), round(lon * 1e7), origin[2]))   # [deg] -> [deg * 1e7]
    return out


class BringUp:
    """Runs the start sequence over ``proc``'s MAVLink port (an AutopilotProcess:
    ``drain_mavlink`` keeps measurements that arrive meanwhile)."""

    def __init__(self, proc, codec, timeout_s: float, now=time.monotonic):
        self.proc, self.codec, self.timeout_s, self.now = proc, codec, timeout_s, now
        self.target = (proc.vid, PLANT_COMPONENT)
        self.reasons: list[tuple[float, int, str]] = []   # (time, severity, text) received
        self.texts = TextAssembler()
        self.sent_at = -1e9          # the last attempt of the command under way
        self.command_under_way: int | None = None
        self._last_hb = -1e9

    def _poll(self, timeout_s: float) -> list:
        """Messages kept by the receiver (acks, requests, texts); heartbeat every second."""
        port = self.proc.port
        if self.now() - self._last_hb >= 1.0:
            port.send(self.proc.heartbeat_packet())
            self._last_hb = self.now()
        self.proc.drain_mavlink(timeout_s)
        out, port.receiver.inbox = port.receiver.inbox, []
        stock = getattr(self.proc, "stock", None)
        for msg in out:
            if stock is not None:
                stock.on_message(msg, self.now())
            if msg.get_type() == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
                for whole in self.texts.feed(msg.get_srcSystem(), *text_chunk(msg), text):
                    self.reasons.append((self.now(), msg.severity, whole))
                    del self.reasons[:-50]   # bounded: only the recent ones matter
        return out

    def reason(self, command: int | None = None) -> str | None:
        """The text that says why the attempt under way was refused: among those since
        it was sent, the newest whose words are the command's, else the newest warning
        or error, else the newest; None if there is none."""
        recent = [(sev, text) for t, sev, text in self.reasons if t >= self.sent_at - 0.05]
        words = REASON_WORDS.get(command, ())
        for pick in (lambda sev, text: any(w in text for w in words),
                     lambda sev, text: sev <= WARNING, lambda sev, text: True):
            found = [text for sev, text in recent if pick(sev, text)]
            if found:
                return found[-1]
        return None

    def _until(self, what: str, send, done, backoff: bool = False, command: int | None = None) -> None:
        """Send, then wait for ``done(msg)``; re-send every RETRY_S until the deadline
        (``backoff``: the wait grows 1.5x a try, to 5 s, for a vehicle not ready yet)."""
        deadline = self.now() + self.timeout_s
        retry = RETRY_S
        self.command_under_way = command   # whose refusal texts to look for
        while self.now() < deadline:
            self.sent_at = self.now()
            send()
            end = self.now() + retry
            if backoff:
                retry = min(5.0, retry * 1.5)
            while self.now() < end:
                for msg in self._poll(min(0.05, max(0.0, end - self.now()))):
                    verdict = done(msg)
                    if verdict is True:
                        return
                    if verdict == "progress":   # the exchange goes on: no re-send yet
                        end = self.now() + RETRY_S
                        continue
                    if isinstance(verdict, str):
                        why = self.reason(self.command_under_way)
                        raise Stalled(f"autopilot {self.proc.vid}: {what} refused ({verdict})"
                                      + (f": {why}" if why else ""))
        why = self.reason(self.command_under_way)
        last = f" (last reason: {why})" if why else ""
        raise Stalled(f"autopilot {self.proc.vid}: no {what} in {self.timeout_s:.0f} s{last}")

    def wait_heartbeat(self) -> None:
        port = self.proc.port
        deadline = self.now() + self.timeout_s
        while self.now() < deadline:
            self._poll(0.05)
            hb = port.receiver.last_heartbeat
            if hb is not None and hb.component_id == PLANT_COMPONENT:
                return
        raise Stalled(f"autopilot {self.proc.vid}: no HEARTBEAT from vehicle "
                      f"{self.proc.vid} in {self.timeout_s:.0f} s")

    def command(self, what: str, command: int, *params: float, persist: bool = False) -> None:
        """One command until ACCEPTED. TEMPORARILY_REJECTED is retried; with ``persist``
        (a stock vehicle refusing while it boots) FAILED and DENIED are too, with
        back-off, each refusal and its STATUSTEXT reason logged."""
        names = {v: k for k, v in RESULTS.items()}

        def done(msg):
            if msg.get_type() != "COMMAND_ACK" or msg.command != command:
                return None
            if msg.result == RESULTS["accepted"]:
                return True
            if msg.result == RESULTS["temporarily_rejected"] or persist:
                reason = self.reason(command) or names.get(msg.result, msg.result)
                print(f"autopilot {self.proc.vid}: {what} refused ({reason}); retrying", flush=True)
                return None
            return names.get(msg.result, str(msg.result))
        self._until(f"acceptance of {what}", lambda: self.proc.port.send(self.codec.command_long(
            self.target, command, *params)), done, backoff=persist, command=command)

    def read_param(self, name: str) -> float:
        codec, port = self.codec, self.proc.port
        found = []

        def done(msg):
            if msg.get_type() == "PARAM_VALUE" and msg.param_id.rstrip("\x00") == name:
                found.append(msg.param_value)
                return True
            return None
        self._until(f"parameter {name}", lambda: port.send(codec.pack(codec.mav.param_request_read_encode(
            *self.target, name.encode("ascii"), -1))), done)
        return found[0]

    def wait_for(self, what: str, ready) -> None:
        deadline = self.now() + self.timeout_s
        while self.now() < deadline:
            self._poll(0.05)
            if ready():
                return
        raise Stalled(f"autopilot {self.proc.vid}: no {what} in {self.timeout_s:.0f} s")

    def run_stock(self, streams, rate_hz: float) -> float:
        """ArduPilot Rover (autopilot/profiles/ardupilot.py): streams, EKF origin, arm, GUIDED,
        each retried until the vehicle is ready. Returns the vehicle's WP_SPEED [m/s]."""
        self.wait_heartbeat()
        wp_speed = self.read_param("WP_SPEED")
        for msg_id in streams:
            self.command(f"SET_MESSAGE_INTERVAL {msg_id}", CMD_SET_MESSAGE_INTERVAL,
                         float(msg_id), 1e6 / rate_hz)          # [Hz] -> interval [us]
        self.wait_for("GPS_GLOBAL_ORIGIN", lambda: self.proc.stock.ekf_origin_xy is not None)
        self.command("arming", CMD_ARM_DISARM, 1.0, persist=True)
        guided = self.codec.mode_number("GUIDED")
        self.command("GUIDED", CMD_DO_SET_MODE, float(MODE_FLAG_CUSTOM), float(guided), persist=True)
        port = self.proc.port
        self.wait_for("HEARTBEAT in GUIDED", lambda: (hb := port.receiver.last_heartbeat) is not None
                      and hb.component_id == PLANT_COMPONENT and hb.custom_mode == guided)
        return wp_speed

    def upload(self, items) -> None:
        """MISSION_COUNT, then every item the vehicle asks for, until its MISSION_ACK."""
        codec, port = self.codec, self.proc.port

        def done(msg):
            kind = msg.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= msg.seq < len(items):
                port.send(codec.mission_item(msg.seq, len(items), *items[msg.seq],
                                             target=self.target))
                return "progress"
            if kind == "MISSION_ACK":
                return True if msg.type == 0 else f"MAV_MISSION_RESULT {msg.type}"
            return None
        self._until("mission upload", lambda: port.send(codec.mission_count(len(items), self.target)),
                    done)

    def run(self, items) -> None:
        self.wait_heartbeat()
        self.upload(items)
        self.command("arming", CMD_ARM_DISARM, 1.0)
        self.command("GUIDED", CMD_DO_SET_MODE, float(MODE_FLAG_CUSTOM),
                     float(self.codec.mode_number("GUIDED")))

"""The SIL plant presenting the face of a stock ArduPilot Rover boat (profile
"ardupilot"), written from Rover's documented behaviour so the CPF autopilot's
ArduPilot profile is exercised end to end on real processes:

- HEARTBEAT autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, type MAV_TYPE_SURFACE_BOAT, Rover's
  mode numbers (sil/vehicle/firmware/state.py modes: HOLD 4, GUIDED 15, MANUAL 0);
- arming refused (COMMAND_ACK FAILED, STATUSTEXT "Arm: System not initialised") for
  ``face_arm_after_s`` after boot, GUIDED refused ("Flight mode change failed") until
  its EKF would use GPS, ``face_guided_after_s`` after boot;
- no ODOMETRY: the state streams the companion asks for with SET_MESSAGE_INTERVAL
  (LOCAL_POSITION_NED about the EKF origin, ATTITUDE, GLOBAL_POSITION_INT,
  GPS_GLOBAL_ORIGIN, VFR_HUD), stamped on its own boot clock;
- the EKF origin is where the vehicle was at boot (not the scenario's origin);
- in GUIDED, SET_POSITION_TARGET_LOCAL_NED (body frame, mask 1511) is a speed (vx,
  capped at WP_SPEED) and a turn rate; its time stamp is not checked (Rover does not);
  no new target for 3 s (fixed in Rover): "target not received last 3secs,
  stopping" and the boat stops, still in GUIDED, until targets come again;
- the companion-heartbeat and setpoint failsafes of our own profile are off;
- its speed loop holds the surge through the water, or (``face_speed_loop = "ground"``)
  the speed over ground along the heading, as Rover's does.
"""
from __future__ import annotations

import math
import time

from runtime.signals import Setpoint

ARM_REFUSED = "Arm: System not initialised"
MODE_REFUSED = "Flight mode change failed"
GUIDED_TIMEOUT_S = 3.0
TIMEOUT_TEXT = "target not received last 3secs, stopping"


def water_speed_for(u_ground: float, psi: float, current: tuple[float, float]) -> float:
    """The surge through the water [m/s] that makes the speed over ground along the heading
    ``u_ground``, as Rover's speed loop holds it (``get_forward_speed``: the EKF's ground
    velocity on the heading, h'v_g = u + h'v_c, sway being across h): u_ground - h'v_c,
    with h = (cos psi, sin psi) and the current (North, East) [m/s] in the NED frame."""
    return u_ground - (math.cos(psi) * current[0] + math.sin(psi) * current[1])


class ArdupilotFace:
    codec_stock = True           # HEARTBEAT says MAV_AUTOPILOT_ARDUPILOTMEGA
    companion_rates = {"HEARTBEAT": 1.0}   # Rover streams its HEARTBEAT from boot
    passive = False              # its target, references and timeout are Rover's own

    def __init__(self, cfg, boot_s):
        """``cfg``: the scenario's [ardupilot] section; ``boot_s()``: seconds since boot."""
        self.cfg, self.boot_s = cfg, boot_s
        self.boot_extra_s = cfg.bring_up_timeout_s   # a boat may take this long to boot
        self.last_target_s: float | None = None   # sim time of the last accepted target
        self.stopped = False
        self._last_stamp_us = -1
        self.ground_loop = cfg.face_speed_loop == "ground"

    def arm_refusal(self) -> str | None:
        return ARM_REFUSED if self.boot_s() < self.cfg.face_arm_after_s else None

    def mode_refusal(self, mode_name: str) -> str | None:
        if mode_name == "GUIDED" and self.boot_s() < self.cfg.face_guided_after_s:
            return MODE_REFUSED
        return None

    def wp_speed(self, cfg) -> float:
        """WP_SPEED at boot [m/s] (its system id parameter is then MAV_SYSID, as Rover's)."""
        return cfg.face_wp_speed_mps

    def telemetry_clock(self, boot_us):
        return boot_us   # stamps on its own boot clock

    def target(self, sp: Setpoint, now_us: int, fc) -> Setpoint:
        """A GUIDED target as Rover reads it: stamped on arrival (later ones of the same
        step 1 us apart, so the newest wins), speed capped at WP_SPEED."""
        wp_speed = fc.params.get("WP_SPEED")
        u = max(-wp_speed, min(wp_speed, sp.surge_mps))
        self._last_stamp_us = max(now_us, self._last_stamp_us + 1)
        return Setpoint(self._last_stamp_us, u, sp.yaw_rate_rps)

    def on_target(self, now_s: float) -> None:
        self.last_target_s = now_s
        self.stopped = False

    def references(self, u: float, r: float, plant, fc) -> tuple[float, float]:
        """The inner loop's (u_ref, r_ref): Rover's GUIDED without targets stops, and stays
        in GUIDED. With ``face_speed_loop = "ground"`` a GUIDED speed is one over ground
        along the heading (``water_speed_for``), with the plant's true heading and current
        (an ideal EKF)."""
        if self.stopped:
            return 0.0, 0.0
        if self.ground_loop and fc.state.mode.name == "GUIDED":
            return water_speed_for(u, plant.state[2], plant.current), r
        return u, r

    def check(self, fc, now_s: float) -> str | None:
        """Rover's 3 s target timeout (our failsafes are off on this face): its text once."""
        return TIMEOUT_TEXT if self.timed_out(now_s, fc.state.mode.name == "GUIDED") else None

    def publish(self, plant, k: int) -> None:
        """No ODOMETRY: the streams the companion asked for (and HEARTBEAT), when due."""
        link = plant.links["companion"]
        names = plant.server.requested["companion"]
        names += plant.server.rates["companion"].due(time.monotonic())
        for packet in plant.telemetry.packets(link.codec, names):
            link.send(packet)
        names.clear()
        plant.flush(link)

    def resend(self, plant) -> None:
        """A stock boat streams what it was asked for, booted or not."""
        self.publish(plant, 0)

    def timed_out(self, now_s: float, guided: bool) -> bool:
        """True once per stop: no target for GUIDED_TIMEOUT_S while in GUIDED."""
        if not guided or self.last_target_s is None or self.stopped:
            return False
        if now_s - self.last_target_s > GUIDED_TIMEOUT_S:
            self.stopped = True
            return True
        return False

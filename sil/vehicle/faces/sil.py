"""The SIL vehicle's own face (profile "sil", docs/design.md section 4): our flight
controller as a companion computer meets it. GUIDED setpoints pass the setpoint guard
with their stamps; the companion-heartbeat and setpoint failsafes run
(sil/vehicle/firmware/state.py); each control tick the vehicle sends ODOMETRY (the
measurement), and HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE when due, all stamped in
sim time; on silence it repeats the last measurement, and a HEARTBEAT every wall second.
"""
from __future__ import annotations

import time

from runtime.signals import Setpoint


class SilFace:
    codec_stock = False          # not a stock Rover (either face says ArduPilot: comms/mavlink_vehicle.py)
    companion_rates: dict[str, float] = {}   # streams at boot: none (ODOMETRY goes every tick)
    boot_extra_s = 0.0           # no boot delay before it can be armed
    # its check, target, on_target and references add nothing to the flight controller's
    # own rules (the failsafes; setpoints and references as they come): a control tick
    # leaves them out (sil/vehicle/step.py)
    passive = True

    def __init__(self, cfg=None, boot_s=None):
        self.stopped = False     # never stops on its own: its failsafes hold instead
        self.last_resent_heartbeat = 0.0

    def wp_speed(self, cfg) -> None:
        return None              # no WP_SPEED parameter

    def telemetry_clock(self, boot_us):
        return None              # telemetry in sim time

    def arm_refusal(self) -> str | None:
        return None

    def mode_refusal(self, mode_name: str) -> str | None:
        return None

    def target(self, sp: Setpoint, now_us: int, fc) -> Setpoint:
        return sp

    def on_target(self, now_s: float) -> None:
        pass

    def references(self, u: float, r: float, plant, fc) -> tuple[float, float]:
        return u, r

    def check(self, fc, now_s: float) -> str | None:
        """The failsafes (HOLD on a lost companion or setpoint stream); nothing to say:
        their STATUSTEXT comes with the flight controller's events."""
        fc.state.check(now_s)
        return None

    def publish(self, plant, k: int) -> None:
        """Measurement k (ODOMETRY), and HEARTBEAT / telemetry when due, to the companion."""
        link = plant.links["companion"]
        codec = link.codec
        names = plant.server.requested["companion"]
        *forged, m = plant.vehicle.measurements(k)   # the scenario's sensor faults first
        for bad in forged:
            link.send(codec.encode_measurement(bad))
        plant.last_packet = codec.encode_measurement(m)
        link.send(plant.last_packet)
        rates = plant.server.rates["companion"]
        if rates.rates:   # streams the companion asked for (SET_MESSAGE_INTERVAL)
            names += rates.due(time.monotonic())
        if k % plant.hb_every == 0:
            names.append("HEARTBEAT")
        if k % plant.tel_every == 0:
            names += ["GLOBAL_POSITION_INT", "ATTITUDE"]
        if names:
            for packet in plant.telemetry.packets(codec, names):
                link.send(packet)
            names.clear()
        plant.flush(link)

    def resend(self, plant) -> None:
        """Silence from the autopilot: measurement again, and a HEARTBEAT every wall
        second (a companion starting up waits for one before it commands anything)."""
        link = plant.links["companion"]
        plant.flush(link)
        link.send(plant.last_packet)
        plant.counts["resends"] += 1
        now = time.monotonic()
        if now - self.last_resent_heartbeat >= 1.0:
            self.last_resent_heartbeat = now
            for packet in plant.telemetry.packets(link.codec, ["HEARTBEAT"]):
                link.send(packet)

"""One vehicle's autopilot step, written once for every mode (docs/design.md section 3):
the autopilot process runs it between its transports, in-process mode calls it directly,
so every intake check applies in every mode.

Intake: a gamma payload is decoded, refused if its kind is not one this mode expects
(``unexpected_kind``: a STOP in lockstep, a READY on an rx key), and passed through the
inbox filter (comms/messages.py ``InboxFilter``); a measurement through plausibility
(autopilot/plausibility.py) against the last one used. A dropped input is counted by
reason and changes no state, so a forged one cannot lock out the genuine ones. Then the
node (autopilot/node.py: observer, outer loop, coordinator) steps on measurement k and
the messages accepted for tick k; the step notes the tick whose step took the target
to the end of the path (gamma(t_k+1) >= the centre path's length).
"""
from __future__ import annotations

from autopilot.plausibility import AHEAD_TICKS, measurement_drop_reason
from comms.messages import ACK, LOST, STATE, DecodeError, GammaMessage, InboxFilter, decode
from runtime.signals import Measurement

LOCKSTEP_KINDS = (STATE, ACK, LOST)   # lockstep and in-process: the run ends by END marks


class AutopilotStep:
    def __init__(self, node, others, max_gamma_rate_mps: float, path_length_m: float,
                 kinds=LOCKSTEP_KINDS):
        """``node``: an AutopilotNode; ``others``: the fleet's other vehicle ids;
        ``kinds``: the gamma message kinds this mode expects on the rx key."""
        self.node, self.kinds, self.path_length = node, kinds, path_length_m
        self.dt_us = node.cfg.dt_us
        self.filter = InboxFilter(node.cfg.vehicle_id, others, node.cfg.gamma0, max_gamma_rate_mps)
        self.last: Measurement | None = None   # the measurement the last tick used
        self.measurement_drops: dict[str, int] = {}
        self.arrival: int | None = None        # the tick whose step took the target to the end

    def payload(self, payload: bytes, now_s: float | None) -> GammaMessage | None:
        """The message, or None (dropped and counted). ``now_s``: this vehicle's sim time
        where clocks are shared (lockstep, in-process), else None (no future-stamp check)."""
        try:
            msg = decode(payload)
        except DecodeError as exc:
            self.filter.dropped[exc.reason] += 1
            return None
        if msg.kind not in self.kinds:
            self.filter.dropped["unexpected_kind"] += 1
            return None
        return msg if self.filter.accept(msg, now_s) else None

    def max_tick(self, extra_ticks: int = 0) -> int:
        """The largest tick a measurement may carry now: the next one, AHEAD_TICKS of
        slack, and ``extra_ticks`` that passed on the wall clock (real time)."""
        last = self.last
        return (-1 if last is None else last.t_us // self.dt_us) + 1 + AHEAD_TICKS + extra_ticks

    def offer(self, m: Measurement, max_tick: int, taken: dict[int, Measurement]) -> None:
        """A measurement from the vehicle: passed over if it repeats one already taken for
        its tick or the last one used (the vehicle re-sends); else taken into ``taken``
        (tick -> measurement) if plausible, or dropped and counted."""
        tick = m.t_us // self.dt_us
        if tick in taken or m == self.last:
            return
        why = measurement_drop_reason(m, self.dt_us, self.last, max_tick)
        if why is None:
            taken[tick] = m
        else:
            self.measurement_drops[why] = self.measurement_drops.get(why, 0) + 1

    def take(self, k: int, samples) -> Measurement | None:
        """In-process: measurement k from the vehicle's ``samples`` of tick k (forged ones
        first), each through ``offer``; None if none passed."""
        if len(samples) == 1:   # the common case, without a dict (nor max_tick's call)
            m, last, dt_us = samples[0], self.last, self.dt_us
            if m.t_us // dt_us == k and m != last:
                max_tick = (-1 if last is None else last.t_us // dt_us) + 1 + AHEAD_TICKS
                why = measurement_drop_reason(m, dt_us, last, max_tick)
                if why is None:
                    return m
                self.measurement_drops[why] = self.measurement_drops.get(why, 0) + 1
                return None
        taken: dict[int, Measurement] = {}
        max_tick = self.max_tick()
        for m in samples:
            self.offer(m, max_tick, taken)
        return taken.get(k)

    def measurement(self, m: Measurement, max_tick: int) -> bool:
        """True: ``m`` may be used for its tick; else dropped and counted by reason."""
        why = measurement_drop_reason(m, self.dt_us, self.last, max_tick)
        if why is not None:
            self.measurement_drops[why] = self.measurement_drops.get(why, 0) + 1
        return why is None

    def step(self, k: int, meas: Measurement, inbox: list[GammaMessage]):
        """Tick k on measurement k and its inbox: (Setpoint, [GammaMessage], Telemetry)."""
        self.last = meas
        sp, outbox, telemetry = self.node.step(meas, inbox)
        if self.arrival is None and self.node.gamma >= self.path_length:   # gamma(t_k+1)
            self.arrival = k
        return sp, outbox, telemetry

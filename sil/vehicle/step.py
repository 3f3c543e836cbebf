"""One vehicle's step, written once for every mode: in-process runs call it directly,
the plant process calls it between its links (docs/design.md section 3).

A control tick (``control_tick``; lockstep and in-process): the vehicle's own checks
(failsafes, or the face's timeouts), the setpoint through the face and the guard, the
references the flight controller gives the inner loop (from the sensor sample at t_k:
its position hold reads the sensors, never the truth), then the dynamics over one
control period [t_k, t_k+1] at the plant rate. Real time runs the same pieces one plant
step at a time (``check``, ``accept``, ``references``), taking setpoints as they come.
A passive face (``SilFace.passive``: its hooks are the failsafes and change nothing
else) is left out of a control tick, as decided when the step is made.
What the sensors send each tick (``measurements``) includes the scenario's forged
samples.
"""
from __future__ import annotations

from runtime.signals import Measurement, Setpoint, setpoint_of


class VehicleStep:
    def __init__(self, plant, fc, face, dt_us: int, faults=()):
        """``plant``: a PlantNode (sil/vehicle/plant.py); ``fc``: its FlightController;
        ``face``: the profile's face (sil/vehicle/faces/); ``dt_us``: the control period;
        ``faults``: the scenario's measurement faults of this vehicle (tick, kind)."""
        self.plant, self.fc, self.face, self.dt_us = plant, fc, face, dt_us
        self.passive = face.passive
        self.faults: dict[int, list[str]] = {}
        for tick, kind in faults:
            self.faults.setdefault(tick, []).append(kind)
        self.said: list[str] = []   # the face's texts for the links (a timeout), not yet sent

    def measurements(self, k: int) -> list[Measurement]:
        """What the sensors send for tick k (the plant at t_k): the scenario's forged
        samples of tick k first, then the genuine one."""
        m = self.plant.measurement()
        kinds = self.faults.get(k)
        if not kinds:
            return [m]
        return [forged_measurement(m, kind, self.dt_us) for kind in kinds] + [m]

    def now_s(self) -> float:
        return self.plant.t_us * 1e-6

    def check(self) -> None:
        text = self.face.check(self.fc, self.plant.t_us * 1e-6)
        if text is not None:
            self.said.append(text)

    def accept(self, sp: Setpoint) -> None:
        """A companion setpoint, through the face (a Rover target is restamped and
        capped) and the setpoint guard; a drop is counted by reason and changes nothing."""
        t_us = self.plant.t_us
        now = t_us * 1e-6
        sp = self.face.target(sp, t_us, self.fc)
        reason = self.fc.accept(sp, now)
        if reason is not None:
            self.fc.drops[reason] = self.fc.drops.get(reason, 0) + 1
        else:
            self.face.on_target(now)

    def references(self) -> tuple[Setpoint, bool]:
        """(u_d, r_d) for the inner loop, stamped now, and whether the motors run. The
        flight controller sees what the vehicle's sensors see: the sample now (the
        measurement's values) and the inner loop's sway estimate, never the truth."""
        plant = self.plant
        sample = plant.measurement() if self.fc.holds_position else None
        u, r, motors = self.fc.references(sample, plant.v_hat)
        u, r = self.face.references(u, r, plant, self.fc)
        return Setpoint(self.plant.t_us, u, r), motors

    def control_tick(self, sp: Setpoint) -> Measurement:
        """Tick k on setpoint k (a dropped one still ends the tick: the vehicle keeps the
        last accepted one); the measurement at t_k+1."""
        if self.passive:
            return self._passive_tick(sp)
        self.check()
        self.accept(sp)
        return self.plant.advance(*self.references())

    def _passive_tick(self, sp: Setpoint) -> Measurement:
        """``control_tick`` on a passive face: ``check``, ``accept`` and ``references``
        as they are with its hooks left out (the face's check is the failsafes; its
        target, on_target and references change nothing)."""
        plant, fc = self.plant, self.fc
        t_us = plant.t_us
        now = t_us * 1e-6
        fc.state.check(now)
        reason = fc.accept(sp, now)
        if reason is not None:
            fc.drops[reason] = fc.drops.get(reason, 0) + 1
        sample = plant.measurement() if fc.holds_position else None
        u, r, motors = fc.references(sample, plant.v_hat)
        return plant.advance(setpoint_of((t_us, u, r)), motors)


def forged_measurement(m: Measurement, kind: str, dt_us: int) -> Measurement:
    """A sensor fault of the scenario's [faults] (runtime/config_world.py): ``m`` made
    wrong in the way ``kind`` names (a NaN position, a surge of 1000 m/s, 10 km east,
    stamped 1000 ticks ahead)."""
    if kind == "non_finite":
        return m._replace(x_m=float("nan"), y_m=float("nan"))
    if kind == "envelope":
        return m._replace(surge_mps=1000.0)
    if kind == "jump":
        return m._replace(y_m=m.y_m + 10_000.0)
    if kind == "future":
        return m._replace(t_us=m.t_us + 1000 * dt_us)
    raise ValueError(f"unknown measurement fault {kind!r}")

"""Position hold (sil/vehicle/firmware/station_keeping.py): the paper's submarine in
POSHOLD holds its position against the scenario's current, the boat's HOLD drifts,
and hostile sensor samples never make the hold law's references non-finite, leave
the setpoint envelope or latch into its estimate.

The vehicle model is driven directly, in process: the plant node (sensor noise on),
the flight controller and the vehicle step of every mode, the mode set by the
DO_SET_MODE service a ground station's ``mode POSHOLD`` reaches. Distances are the
ground truth's."""
from __future__ import annotations

import functools
import math

import pytest

from comms.mavlink_vehicle import CMD_ARM_DISARM, CMD_DO_SET_MODE, Command, VehicleCodec
from runtime.config import load_scenario
from runtime.signals import Measurement, Setpoint
from sil.vehicle.build import flight_controller, plant_node
from sil.vehicle.faces.sil import SilFace
from sil.vehicle.firmware.parameters import BY_NAME
from sil.vehicle.firmware.params import float32
from sil.vehicle.firmware.state import Mode
from sil.vehicle.firmware.station_keeping import (E_MAX_M, REACQUIRE_S, Estimate, HoldGains,
                                                  hold_references, navigate)
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.server import VehicleServer
from sil.vehicle.step import VehicleStep

from conftest import PAPER

SCENARIO = PAPER / "strategy2-event.toml"
DT_US = 100_000                     # the control period of the paper scenarios
GCS = (255, 190)
GAINS = HoldGains(*(BY_NAME[n].default for n in                  # the declared defaults
                   ("PH_SPEED_MAX", "PH_RADIUS", "PH_HDG_GAIN", "PH_YAW_RATE_MAX", "PH_CUR_TAU")))


@functools.lru_cache(maxsize=None)
def _loaded(overrides: tuple[str, ...]):
    return load_scenario(SCENARIO, list(overrides))


class Vehicle:
    """Vehicle 1 of the paper scenario: plant, flight controller, step and its MAVLink
    services on a GCS link of the scenario's vehicle type."""

    def __init__(self, *overrides: str):
        loaded = _loaded(overrides)
        self.plant, self.fc = plant_node(loaded, 1), flight_controller(loaded, 1)
        self.step = VehicleStep(self.plant, self.fc, SilFace(), DT_US)
        codec = VehicleCodec(1, 1, loaded.scenario.mavlink.vehicle_type)
        self.codec = codec
        self.server = VehicleServer(self.fc, {"gcs": codec}, {"gcs": StreamRates({})})
        self.current = loaded.scenario.environment.current_mps

    def command(self, command: int, *params: float) -> None:
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.server.handle("gcs", Command(command, p, 1, 1), GCS, self.step.now_s())
        assert self.server.refused_commands == 0

    def mode(self, name: str) -> None:
        """DO_SET_MODE as a GCS sends it: custom mode by the vehicle type's number."""
        self.command(CMD_DO_SET_MODE, 1.0, float(self.codec.modes[name]))

    def run(self, seconds: float, surge: float = 1.25) -> list[tuple[float, float]]:
        """Control ticks with the companion's setpoint (surge, 0) and its heartbeat; the
        true position at the start of each tick."""
        out = []
        for _ in range(round(seconds * 1e6 / DT_US)):
            self.fc.state.on_companion_heartbeat(self.step.now_s())
            out.append(self.plant.truth[:2])
            self.step.control_tick(Setpoint(self.plant.t_us, surge, 0.0))
        return out


def _distances(track, point) -> list[float]:
    return [math.hypot(x - point[0], y - point[1]) for x, y in track]


def _hold_from_cruise(seed: int):
    v = Vehicle(f"run.seed={seed}")
    assert v.fc.holds_position and math.hypot(*v.current) > 0.2
    v.fc.start_guided(0.0)
    v.run(20.0)                               # 20 s at 1.25 m/s
    v.mode("POSHOLD")
    assert v.fc.state.mode == Mode.HOLD and v.fc.state.holding
    track = v.run(60.0)
    return v, _distances(track, v.fc.hold_point)


@pytest.mark.parametrize("seed", [1, 2])
def test_the_submarine_holds_its_position_after_cruising(seed):
    """POSHOLD entered at 1.25 m/s: the hull stops past the hold point (thrust-limited),
    comes back, and holds it within 0.5 m from 30 s on; the current is 0.22 m/s, so
    drifting would take it 13 m away in 60 s."""
    v, d = _hold_from_cruise(seed)
    print(f"seed {seed}: max {max(d):.2f} m, after 30 s {max(d[300:]):.2f} m, "
          f"last 10 s {max(d[500:]):.2f} m")
    assert max(d) < 4.0
    assert max(d[300:]) < 0.5
    assert max(d[500:]) < 0.3
    c_hat = (v.fc.estimate.cx_mps, v.fc.estimate.cy_mps)       # the current, estimated
    assert math.dist(c_hat, v.current) < 0.03
    assert v.fc.references(v.plant.measurement(), v.plant.v_hat)[2]   # motors on


def test_the_submarine_holds_where_it_was_armed_in_poshold():
    """Booted in HOLD (POSHOLD), armed at rest at t = 0 with nothing estimated yet."""
    v = Vehicle("run.seed=3")
    v.command(CMD_ARM_DISARM, 1.0)
    track = v.run(60.0)
    start = track[0]
    assert math.dist(v.fc.hold_point, start) < 1.0            # the noisy first sample
    d = _distances(track, v.fc.hold_point)
    print(f"from rest: max {max(d):.2f} m, after 30 s {max(d[300:]):.2f} m")
    assert max(d) < 2.5 and max(d[300:]) < 0.5


def test_the_boats_hold_drifts_with_the_current():
    """A surface boat (Rover numbering): HOLD is Rover's, no position hold; zero
    references, it stops in the water and drifts at the current's speed, its thrust
    idle once stopped."""
    v = Vehicle("run.seed=1", "mavlink.vehicle_type=surface_boat")
    assert not v.fc.holds_position
    v.fc.start_guided(0.0)
    v.run(20.0)
    v.mode("HOLD")
    assert v.fc.references(v.plant.measurement(), v.plant.v_hat) == (0.0, 0.0, True)
    track = v.run(30.0)
    thrust = []
    for _ in range(300):
        thrust.append(abs(v.plant.thrust))
        track += v.run(0.1)
    drift = math.dist(track[-1], track[300]) / 30.0             # the last 30 s
    assert abs(drift - math.hypot(*v.current)) < 0.02, drift
    assert sum(thrust) / len(thrust) < 0.05 * v.plant.params.tau_u_max
    assert math.dist(track[-1], track[0]) > 10.0


def test_guided_is_unchanged_where_hold_holds_position():
    """In GUIDED the flight controller's references are the companion's, exactly."""
    v = Vehicle("run.seed=1")
    v.fc.start_guided(0.0)
    v.fc.state.on_companion_heartbeat(0.0)
    v.step.accept(Setpoint(0, 1.1, -0.05))
    assert v.fc.references(v.plant.measurement(), v.plant.v_hat) == (1.1, -0.05, True)
    assert v.fc.estimate is not None and v.fc.hold_point is None


def test_a_param_set_changes_the_hold():
    v = Vehicle("run.seed=1")
    assert v.fc.hold_gains == tuple(map(float32, GAINS))
    assert v.fc.params.set("PH_RADIUS", 10.0, 0.0, "test").ok
    v.fc.apply_params()
    assert v.fc.hold_gains.radius_m == 10.0


# ---- the pure law -------------------------------------------------------------------------

def test_at_the_hold_point_it_heads_into_the_drift_and_surges_against_it():
    c = (0.2, 0.1)
    into = math.atan2(-c[1], -c[0])
    est = Estimate(0, 5.0, -3.0, *c, into)
    u, r = hold_references(est, 5.0, -3.0, GAINS, 5.0, 2.0)
    assert u == pytest.approx(math.hypot(*c)) and r == pytest.approx(0.0, abs=1e-12)
    u, r = hold_references(est._replace(heading_rad=into + 0.5), 5.0, -3.0, GAINS, 5.0, 2.0)
    assert r < 0 and u == pytest.approx(math.hypot(*c) * math.cos(0.5))


def test_far_away_it_turns_toward_the_point_at_the_capped_yaw_rate():
    est = Estimate(0, 0.0, 0.0, 0.0, 0.0, 0.0)                 # heading North
    u, r = hold_references(est, 0.0, 100.0, GAINS, 5.0, 2.0)   # the point due East
    assert r == GAINS.yaw_rate_max_rps and u == pytest.approx(0.0, abs=1e-12)
    u, r = hold_references(est, 100.0, 0.0, GAINS, 5.0, 2.0)   # due North
    assert u == pytest.approx(GAINS.speed_max_mps) and r == 0.0
    u, r = hold_references(est, 100.0, 0.0, GAINS, 0.3, 0.1)   # the setpoint envelope
    assert u == 0.3
    assert hold_references(est, 0.0, 100.0, GAINS, 5.0, 0.1)[1] == 0.1


def test_the_observer_finds_the_current_from_clean_samples():
    """Stopped in the water in a (0.3, -0.2) m/s current: c_hat converges to it."""
    est, x, y = None, 10.0, 20.0
    for k in range(600):
        est = navigate(est, k * DT_US, x, y, 1.0, 0.0, 0.0, 0.0, GAINS.current_tau_s)
        x, y = x + 0.03, y - 0.02
    assert math.dist((est.cx_mps, est.cy_mps), (0.3, -0.2)) < 1e-3


# ---- hostile samples -------------------------------------------------------------------------

HOSTILE = {
    "nan position": dict(x_m=math.nan), "inf position": dict(y_m=math.inf),
    "nan heading": dict(heading_rad=math.nan), "-inf surge": dict(surge_mps=-math.inf),
    "nan yaw rate": dict(yaw_rate_rps=math.nan), "huge position": dict(x_m=1e300),
    "far position": dict(y_m=1e9), "surge 1000 m/s": dict(surge_mps=1000.0),
    "yaw rate 1e6": dict(yaw_rate_rps=1e6), "10 km east": "jump",
}


def _bounded(refs, fc) -> bool:
    u, r, motors = refs
    r_max = min(fc.hold_gains.yaw_rate_max_rps, fc.envelope.r_max_rps)
    return (motors and math.isfinite(u) and math.isfinite(r)
            and abs(u) <= fc.envelope.u_max_mps and abs(r) <= r_max)


def _holding_twin():
    v = Vehicle("run.seed=1")
    v.fc.start_guided(0.0)
    v.run(20.0)
    v.mode("POSHOLD")
    v.run(5.0)
    return v


@pytest.mark.parametrize("kind", HOSTILE)
def test_a_hostile_sample_neither_breaks_nor_latches_the_hold(kind):
    """One hostile sample handed to the holding flight controller, against a twin that
    never sees it: invalid ones change nothing (the runs stay equal), a valid one 10 km
    off weighs as one E_MAX_M off, is forgotten, and the hold goes on."""
    v, twin = _holding_twin(), _holding_twin()
    fc, m = v.fc, v.plant.measurement()
    bad = m._replace(y_m=m.y_m + 10_000.0) if HOSTILE[kind] == "jump" else m._replace(**HOSTILE[kind])
    before, point = fc.estimate, fc.hold_point
    assert _bounded(fc.references(bad, v.plant.v_hat), fc)
    assert fc.hold_point == point
    if HOSTILE[kind] == "jump":        # p_hat from its dead reckoning, c_hat
        dt, psi, w = (m.t_us - before.t_us) * 1e-6, m.heading_rad, 1.0 / GAINS.current_tau_s
        vx = m.surge_mps * math.cos(psi) - v.plant.v_hat * math.sin(psi) + before.cx_mps
        vy = m.surge_mps * math.sin(psi) + v.plant.v_hat * math.cos(psi) + before.cy_mps
        reckoned = (before.x_m + dt * vx, before.y_m + dt * vy)
        assert math.dist(fc.estimate[1:3], reckoned) <= 2 * w * dt * E_MAX_M + 1e-9
        assert math.dist(fc.estimate[3:5], before[3:5]) <= w * w * dt * E_MAX_M + 1e-12
    track, clean = v.run(20.0), twin.run(20.0)
    if HOSTILE[kind] == "jump":
        assert max(math.dist(p, q) for p, q in zip(track, clean)) < 0.1
        assert math.dist(fc.estimate[1:3], twin.fc.estimate[1:3]) < 0.05   # forgotten
    else:
        assert track == clean and fc.estimate == twin.fc.estimate


def test_hostile_values_everywhere_keep_the_references_finite_and_bounded():
    """Every field hostile at once, and hold points and estimates at the extremes."""
    v = Vehicle("run.seed=1")
    v.command(CMD_ARM_DISARM, 1.0)
    fc = v.fc
    for value in (math.nan, math.inf, -math.inf, 1e300, -1e300, 1e6, 0.0):
        for t_us in (0, 100_000, -5, 2**62):
            m = Measurement(t_us, value, value, value, value, value)
            assert _bounded(fc.references(m, value), fc), (value, t_us)
    fc.hold_point = (1e6, -1e6)
    assert _bounded(fc.references(v.plant.measurement(), 0.0), fc)
    est = Estimate(0, -1e6, 1e6, 2.0, -2.0, 1e6)
    for g in (GAINS, HoldGains(5.0, 0.1, 10.0, 10.0, 0.5), HoldGains(0.05, 100.0, 0.01, 0.01, 600.0)):
        u, r = hold_references(est, 1e6, -1e6, g, 5.0, 2.0)
        assert math.isfinite(u) and math.isfinite(r) and abs(u) <= 5.0 and abs(r) <= 2.0


def test_a_bad_first_sample_is_left_behind():
    """An estimate started from a sample 10 km off follows the genuine samples again
    after REACQUIRE_S (the estimate, not the sensors, was wrong)."""
    est = navigate(None, 0, 10_000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0)
    k = 1                                            # genuine samples from tick 1 on
    while k * DT_US < DT_US + REACQUIRE_S * 1e6:
        est = navigate(est, k * DT_US, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 5.0)
        assert est.x_m > 9000.0
        k += 1
    est = navigate(est, k * DT_US, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 5.0)
    assert (est.x_m, est.y_m) == (1.0, 2.0)


@pytest.mark.parametrize("vehicle_type", ["submarine", "surface_boat"])
def test_a_passive_faces_control_tick_is_the_one_through_its_hooks(vehicle_type):
    """SilFace says it is passive and a control tick leaves its hooks out: the same
    ticks through them (the face told otherwise) give the same floats, drops and events,
    over setpoints the guard passes and drops, a failsafe and a hold."""
    hooked = SilFace()
    hooked.passive = False
    ticks = []
    for face in (SilFace(), hooked):
        v = Vehicle("run.seed=4", f"mavlink.vehicle_type={vehicle_type}")
        v.step = VehicleStep(v.plant, v.fc, face, DT_US)
        assert v.step.passive is face.passive
        v.fc.start_guided(0.0)
        out = []
        for k in range(400):
            if k < 150:   # then the companion goes silent: the heartbeat failsafe
                v.fc.state.on_companion_heartbeat(v.step.now_s())
            stamp = v.plant.t_us - (10 * DT_US if k % 7 == 3 else 0)   # some too old
            out.append(v.step.control_tick(Setpoint(stamp, 1.0 + 0.001 * k, 0.01)))
            if k == 300:
                v.mode("POSHOLD" if vehicle_type == "submarine" else "HOLD")
        ticks.append((out, v.plant.state, v.plant.steps, v.plant.saturated_steps,
                      v.plant.thrust, dict(v.fc.drops), v.fc.state.events, v.fc.estimate,
                      v.fc.hold_point))
    assert ticks[0] == ticks[1]
    assert ticks[0][5] and any(e.kind == "failsafe" for e in ticks[0][6])


def test_advance_is_its_plant_steps():
    """PlantNode.advance (one control period in one loop) == steps_per_tick calls of
    PlantNode.step: the same state, sensor samples and counts."""
    a, b = Vehicle("run.seed=5").plant, Vehicle("run.seed=5").plant
    for k in range(300):
        sp, motors = Setpoint(a.t_us, 1.5 * math.sin(0.01 * k), 0.05), k % 50 != 7
        m = a.advance(sp, motors)
        for _ in range(b.steps_per_tick):
            b.step(sp, motors)
        assert m == b.measurement()
        assert (a.state, a.sample, a.t_us, a.v_hat, a.u_filt, a.r_filt, a.thrust) == \
            (b.state, b.sample, b.t_us, b.v_hat, b.u_filt, b.r_filt, b.thrust)
    assert (a.steps, a.saturated_steps) == (b.steps, b.saturated_steps) and a.saturated_steps

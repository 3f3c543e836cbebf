"""autopilot.core.kalman_observer: the Kalman filter alternative to eq. (6), on the SIL plant
(eqs. 1-2 by RK4 with its inner loop and sensor noise), the node wiring and the config."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.build import autopilot_node, kalman_tuning
from autopilot.core.kalman_observer import KalmanObserver, KalmanTuning
from autopilot.core.observer import (ObserverGains, SwayModel, initial_observer_state,
                                     observer_step)
from autopilot.plausibility import measurement_drop_reason
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.signals import Setpoint
from runtime.vehicle import load_vehicle
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.plant import PlantNode, SensorNoise

ROOT = Path(__file__).resolve().parents[1]
MAIN = ROOT / "configs" / "paper" / "strategy2-event.toml"
P = load_vehicle(ROOT / "configs" / "vehicles" / "sirene.toml")
M = SwayModel.from_vehicle(P)
DT, DT_US = 0.1, 100_000
PAPER_NOISE = SensorNoise(0.3, math.radians(0.5), 0.02, math.radians(0.2))


def tuning(noise: SensorNoise, walk=0.002) -> KalmanTuning:
    """As autopilot/build.py derives it (1.25 m/s path speed, 0.02 m/s model term)."""
    sw = math.sqrt(noise.surge_mps ** 2 + (1.25 * noise.heading_rad) ** 2 + 0.02 ** 2)
    return KalmanTuning(noise.position_m, sw, walk, 0.5)


def weave(t: float) -> float:
    """Yaw-rate reference [rad/s]: straight, a 30 m-radius-like turn, then a weave."""
    return 0.0 if t < 40.0 else 0.04 if t < 120.0 else 0.05 * math.sin(2 * math.pi * t / 50.0)


def drive(current, noise=PAPER_NOISE, seed=1, T=240.0, psi0=0.4, start_current=(0.0, 0.0),
          r_ref=weave):
    """The SIL plant (50 Hz, inner loop) at u_d = 1.25 m/s, r_d = r_ref(t), the filter and
    eq. (6) fed its measurements at 10 Hz. Returns per tick: truth, measurement, the
    filter's posterior at t_k, eq. (6)'s estimate at t_k and the filter's covariance."""
    plant = PlantNode(1, P, InnerLoopGains(1500.0, 3000.0, 2.0), current, noise,
                      np.random.default_rng(seed), (0.0, 0.0, psi0, 1.25, 0.0, 0.0), 20_000, 5)
    kf = KalmanObserver(tuning(noise), M, DT)
    truth, meas, est, est6, cov = [], [], [], [], []
    m = plant.measurement()
    kf.start(m.x_m, m.y_m, start_current)
    e6 = initial_observer_state(m.x_m, m.y_m)
    for k in range(round(T / DT)):
        e = kf.est if k == 0 else kf.correct(m.x_m, m.y_m)
        truth.append(plant.truth), meas.append(m), est.append(e), est6.append(e6)
        cov.append(kf.covariance.copy())
        kf.predict(m.heading_rad, m.surge_mps, m.yaw_rate_rps)
        e6 = observer_step(e6, m.x_m, m.y_m, m.heading_rad, m.surge_mps, m.yaw_rate_rps,
                           ObserverGains(1.0, 1.0, 0.2, 0.2), M, DT)
        m = plant.advance(Setpoint(k * DT_US, 1.25, r_ref(k * DT)))
    return np.array(truth), np.array(meas), np.array(est), np.array(est6), np.array(cov)


def current_error(est, current):
    return np.hypot(est[:, 2] - current[0], est[:, 3] - current[1])


@pytest.mark.parametrize("current", [(0.2, 0.1), (-0.3, 0.05), (0.0, -0.25)])
@pytest.mark.parametrize("psi0", [0.4, -2.0])
def test_current_estimate_converges_with_noise(current, psi0):
    truth, _, est, est6, _ = drive(current, psi0=psi0)
    err = current_error(est, current)
    assert err[0] > 0.2                                     # it starts at zero current
    settled = err[round(60 / DT):]                          # after 60 s, turns included
    assert settled.max() < 0.03
    assert settled.mean() < 0.5 * current_error(est6, current)[round(60 / DT):].mean()
    # and it is the inertial current: a frame or sign error would move it with heading
    assert np.ptp(truth[round(60 / DT):, 2]) > 1.0          # the heading did change


def test_zero_noise_true_current_stays_at_truth():
    current = (0.2, 0.1)
    for r_ref in (lambda t: 0.0, weave):
        _, _, est, _, _ = drive(current, SensorNoise(0.0, 0.0, 0.0, 0.0), start_current=current,
                                r_ref=r_ref)
        err = current_error(est, current)
        bound = 1e-9 if r_ref(100.0) == 0.0 else 0.005      # turns: (6c) Euler vs RK4 sway
        assert err.max() < bound


def test_covariance_spd_and_position_better_than_measurement():
    truth, meas, est, _, cov = drive((0.2, 0.1), seed=3)
    for P_k in cov[::10]:
        assert np.allclose(P_k, P_k.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(0.5 * (P_k + P_k.T)).min() > 0.0
    late = slice(round(30 / DT), None)
    est_err = np.hypot(est[late, 0] - truth[late, 0], est[late, 1] - truth[late, 1])
    raw_err = np.hypot(meas[late, 1] - truth[late, 0], meas[late, 2] - truth[late, 1])
    assert np.sqrt(np.mean(est_err ** 2)) < 0.5 * np.sqrt(np.mean(raw_err ** 2))
    # the filter says how good it is: its position sigma is of the size of its error
    sigma = np.sqrt(cov[late, 0, 0] + cov[late, 1, 1])
    assert 0.3 < np.sqrt(np.mean(est_err ** 2)) / sigma.mean() < 3.0


def test_innovation_sign_pulls_current_estimate():
    kf = KalmanObserver(tuning(PAPER_NOISE), M, DT)
    kf.start(0.0, 0.0)
    kf.predict(0.0, 0.0, 0.0)
    est = kf.correct(1.0, 0.0)             # measured North of the prediction
    assert est[2] > 0.0 and abs(est[3]) < 1e-12 and 0.0 < est[0] < 1.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_values_never_latch(bad):
    kf = KalmanObserver(tuning(PAPER_NOISE), M, DT)
    kf.start(0.0, 0.0)
    ref = KalmanObserver(tuning(PAPER_NOISE), M, DT)
    ref.start(0.0, 0.0)
    for k in range(1, 300):
        x, y, psi, u, r = 0.125 * k + 0.02 * k, 0.01 * k, 0.0, 1.25, 0.0
        ref.correct(x, y), ref.predict(psi, u, r)
        kf.correct(bad if k == 50 else x, y)
        kf.predict(bad if k == 80 else psi, bad if k == 90 else u, bad if k == 95 else r)
        assert all(math.isfinite(v) for v in kf.est)
        assert np.isfinite(kf.covariance).all()
    assert kf.rejected == 4
    assert math.hypot(kf.est[2] - ref.est[2], kf.est[3] - ref.est[3]) < 1e-3


def test_hostile_measurements_end_to_end_through_plausibility():
    """The autopilot process's path (autopilot/process.py): each measurement passes
    measurement_drop_reason; a dropped one is a skipped tick. The node, with the
    Kalman observer, keeps a finite state and still finds the current."""
    loaded = load_scenario(MAIN, ["observer.kind=kalman", "run.seed=4"])
    node = autopilot_node(loaded, 1)
    plant = PlantNode(1, P, InnerLoopGains(1500.0, 3000.0, 2.0), (0.2, 0.1), PAPER_NOISE,
                      np.random.default_rng(4), (-20.0, -15.0, math.radians(45.0), 0.0, 0.0, 0.0),
                      20_000, 5)
    m, last, sp, drops = plant.measurement(), None, Setpoint(0, 0.0, 0.0), {}
    hostile = {100: dict(x_m=float("nan")), 200: dict(heading_rad=float("inf")),
               300: dict(surge_mps=-1e30), 400: dict(x_m=1e4), 500: dict(yaw_rate_rps=float("nan"))}
    for k in range(1500):
        fed = m._replace(**hostile.get(k, {}))
        why = measurement_drop_reason(fed, DT_US, last, k + 10)
        if why is None:
            sp, _, _ = node.step(fed, [])
            last = fed
            assert all(math.isfinite(v) for v in node.est)
            assert math.isfinite(sp.surge_mps) and math.isfinite(sp.yaw_rate_rps)
        else:
            drops[why] = drops.get(why, 0) + 1
        m = plant.advance(Setpoint(k * DT_US, sp.surge_mps, sp.yaw_rate_rps))
    assert drops == {"non_finite": 3, "envelope": 1, "jump": 1}
    assert math.hypot(node.est[2] - 0.2, node.est[3] - 0.1) < 0.03


def test_tuning_is_validated():
    with pytest.raises(ValueError, match="velocity_noise_mps"):
        KalmanTuning(0.3, -0.1, 0.002, 0.5)
    with pytest.raises(ValueError, match="both be 0"):
        KalmanTuning(0.3, 0.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="dt"):
        KalmanObserver(tuning(PAPER_NOISE), M, 0.0)


def test_config_kalman_loads_and_is_tuned_from_the_scenario():
    loaded = load_scenario(MAIN, ["observer.kind=kalman", "noise.position_m=1.0"])
    scn = loaded.scenario
    assert scn.observer.kind == "kalman" and scn.observer.control_position == "measured"
    t = kalman_tuning(scn)
    assert t.position_noise_m == 1.0
    assert t.velocity_noise_mps == pytest.approx(math.hypot(
        0.02, 1.25 * math.radians(0.5), scn.observer.kalman_model_velocity_mps))
    assert autopilot_node(loaded, 1).kalman is not None
    eq6 = load_scenario(MAIN)
    assert eq6.scenario.observer.kind == "eq6" and kalman_tuning(eq6.scenario) is None
    assert autopilot_node(eq6, 1).kalman is None


@pytest.mark.parametrize("override, words", [
    ("observer.kind=foo", ["'observer.kind'", "'foo'", "'eq6'", "'kalman'"]),
    ("observer.kalman_current_walk_mps_per_sqrt_s=-0.1",
     ["'observer.kalman_current_walk_mps_per_sqrt_s'", "-0.1", "greater than 0"]),
    ("observer.kalman_model_velocity_mps=-1.0",
     ["'observer.kalman_model_velocity_mps'", "-1.0", "greater than or equal to 0"]),
    ("observer.kalman_current0_mps=0.0", ["'observer.kalman_current0_mps'", "greater than 0"]),
    ("observer.control_position=filtered",
     ["'observer.control_position'", "'filtered'", "'measured'", "'estimate'"]),
])
def test_config_errors_name_key_value_and_allowed(override, words):
    with pytest.raises(ConfigError) as exc:
        load_scenario(MAIN, [override])
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize("position", ["measured", "estimate"])
def test_inprocess_paper_run_with_kalman(position):
    from conftest import run_paper
    m, _ = run_paper("strategy2-event", 1, "observer.kind=kalman",
                     f"observer.control_position={position}")
    assert m["current_error_final_mps"] < 0.05
    assert m["pf_error_final_m"] < 0.5

"""autopilot.core.surge_model: the observer without a water-speed sensor (docs/observers.md,
"Without a water-speed sensor"). The law's property on a straight leg with no turn (the
current converges with the surge model; with the ground-velocity estimate its
along-heading part stays where it started), the model's bias when it is wrong, the node
wiring, the configuration and its hostile values, and a short paper run in process."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.build import autopilot_node, surge_response
from autopilot.core.observer import (ObserverGains, SwayModel, initial_observer_state,
                                     observer_step, surge_from_ground_velocity)
from autopilot.core.surge_model import SurgeResponse, surge_step, surge_target, top_speed
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.signals import Measurement, Setpoint
from runtime.vehicle import load_vehicle
from sil.dynamics.inner_loop import InnerLoopGains
from sil.vehicle.plant import PlantNode, SensorNoise

ROOT = Path(__file__).resolve().parents[1]
MAIN = ROOT / "configs" / "paper" / "strategy2-event.toml"
FIELD = ROOT / "configs" / "field" / "ardupilot-boats.toml"
P = load_vehicle(ROOT / "configs" / "vehicles" / "sirene.toml")
M = SwayModel.from_vehicle(P)
G = ObserverGains(1.0, 1.0, 0.2, 0.2)
DT = 0.1
CURRENT = (0.2, 0.1)
PSI = 0.4                         # a straight leg, heading 23 deg: no turn anywhere


def command(t: float) -> float:
    """The speed command on the leg [m/s]: 1.25, and 1.45 every other 30 s."""
    return 1.25 + 0.2 * (int(t // 30.0) % 2)


def straight_leg(surge_input: str, truth=SurgeResponse(1.5), model=SurgeResponse(1.5),
                 T=300.0, current=CURRENT, psi=PSI):
    """A boat whose surge follows ``truth`` exactly (sub-stepped), on a straight leg in
    ``current``; observer (6) on its exact position, its surge input ``surge_input``:
    "model" (predicted by ``model`` from the command), "estimate" (the heading
    projection of the ground velocity less the current estimate, what a stock boat
    without the model gives) or "measured". Returns per tick (t, true surge, estimate)."""
    h = (math.cos(psi), math.sin(psi))
    x = y = u = 0.0
    u_hat = 0.0
    est = initial_observer_state(x, y)
    out = []
    for k in range(round(T / DT)):
        t = k * DT
        u_d = command(t)
        vg = (h[0] * u + current[0], h[1] * u + current[1])     # ground velocity at t_k
        if surge_input == "model":
            u_hat, u_in = surge_step(u_hat, u_d, model, DT)
        elif surge_input == "estimate":
            u_in = surge_from_ground_velocity(vg[0], vg[1], psi, est[2], est[3])
        else:
            u_in = u
        out.append((t, u, est))
        est = observer_step(est, x, y, psi, u_in, 0.0, G, M, DT)
        for _ in range(10):                                      # the boat, at 100 Hz
            u_next, u_mean = surge_step(u, u_d, truth, DT / 10)
            x += DT / 10 * (h[0] * u_mean + current[0])
            y += DT / 10 * (h[1] * u_mean + current[1])
            u = u_next
    return out


def along_across(est, current=CURRENT, psi=PSI):
    ex, ey = est[2] - current[0], est[3] - current[1]
    c, s = math.cos(psi), math.sin(psi)
    return c * ex + s * ey, -s * ex + c * ey


# ---- the law -----------------------------------------------------------------------------

def test_the_model_is_an_exact_first_order_lag_capped():
    resp = SurgeResponse(2.0, gain=0.9, cap_mps=1.5)
    assert surge_target(1.0, resp) == pytest.approx(0.9)
    assert surge_target(3.0, resp) == 1.5 and surge_target(-3.0, resp) == -1.5
    u = 0.0
    for _ in range(20):                    # 2 s = T_u: 1 - 1/e of the way
        u, mean = surge_step(u, 1.0, resp, DT)
    assert u == pytest.approx(0.9 * (1 - math.exp(-1.0)), rel=1e-12)
    u2, mean = surge_step(0.5, 1.0, resp, DT)
    assert mean == pytest.approx(0.5 * (0.5 + u2))
    for _ in range(1000):
        u, _ = surge_step(u, 5.0, resp, DT)
    assert u == pytest.approx(1.5)         # held at the cap


def test_top_speed_balances_thrust_and_damping():
    u = top_speed(P.X_u, P.X_uu, P.tau_u_max)
    assert P.d_u(u) * u == pytest.approx(P.tau_u_max)
    assert u == pytest.approx(1.607, abs=1e-3)
    assert top_speed(-200.0, 0.0, 2000.0) == pytest.approx(10.0)   # linear damping only


@pytest.mark.parametrize("field, value", [
    ("time_constant_s", 0.0), ("time_constant_s", -1.0), ("time_constant_s", math.nan),
    ("time_constant_s", math.inf), ("gain", 0.0), ("gain", math.inf), ("cap_mps", -1.0),
    ("cap_mps", math.nan), ("gain", True), ("cap_mps", "2"),
])
def test_the_model_refuses_hostile_values(field, value):
    kwargs = {"time_constant_s": 1.0, field: value}
    with pytest.raises(ValueError, match=field):
        SurgeResponse(**kwargs)


@pytest.mark.parametrize("psi", [PSI, math.pi, -2.0])
def test_current_converges_on_a_straight_leg_with_the_model(psi):
    """No turn at all: with the surge predicted from the command, eq. (6) finds the whole
    current, the along-heading part included (to 5 mm/s within 120 s)."""
    run = straight_leg("model", psi=psi)
    late = [r for r in run if r[0] >= 120.0]
    worst = max(math.hypot(*along_across(e, psi=psi)) for _, _, e in late)
    assert worst < 0.005


def test_without_the_model_the_along_heading_current_stays_where_it_started():
    """The contrast: surge = h'(v_ground - v_hat_c) takes the current estimate out of
    (6a) along the heading; on a straight leg its along-heading error is never corrected
    (it stays at the true along-heading current, the estimate starting at zero), while
    the across-heading part converges."""
    run = straight_leg("estimate")
    h_c = math.cos(PSI) * CURRENT[0] + math.sin(PSI) * CURRENT[1]      # 0.223 m/s
    late = []
    for t, _, e in run:
        along, across = along_across(e)
        assert abs(along + h_c) < 0.1 * h_c        # held near v_hat_c . h = 0 (the start's
        if t >= 120.0:                             # acceleration moves it by 0.013 m/s)
            assert abs(across) < 0.005
            late.append(along)
    assert max(late) - min(late) < 0.003           # and it goes nowhere
    # the measured surge (eq. 6 as the paper has it) converges: the reference
    late = [e for t, _, e in straight_leg("measured") if t >= 120.0]
    assert max(math.hypot(*along_across(e)) for e in late) < 0.005


def test_a_wrong_gain_biases_the_current_by_the_surge_error():
    """The derivation's bias: v_hat_c -> v_c + h (u - u_hat). With K 2 % low the
    along-heading current carries 2 % of the surge at the end of each held command."""
    run = straight_leg("model", model=SurgeResponse(1.5, gain=0.98))
    for t_end in (89.9, 119.9, 179.9, 209.9):
        t, u, e = min(run, key=lambda r: abs(r[0] - t_end))
        along, across = along_across(e)
        assert along == pytest.approx(0.02 * u, abs=0.002)
        assert abs(across) < 0.002


def test_a_wrong_time_constant_only_disturbs_the_speed_changes():
    """T_u 0.8 s against the boat's 1.5 s: a transient at each command step, none on a
    held command (the observer's own settling, ~25 s, after each step)."""
    run = straight_leg("model", model=SurgeResponse(0.8))
    worst_after_step = max(math.hypot(*along_across(e)) for t, _, e in run if t >= 60.0)
    assert 0.001 < worst_after_step < 0.03
    for t_end in (89.9, 149.9, 209.9, 269.9):
        _, _, e = min(run, key=lambda r: abs(r[0] - t_end))
        assert math.hypot(*along_across(e)) < 0.003


def sil_plant_leg(surge_input: str, T=200.0, seed=1):
    """Our plant (eqs. 1-2, its inner loop, the paper's sensor noise) on a straight line
    at the commands of ``command``: observer (6) with the surge model of the scenario's
    defaults (T_u = 1 s, K = 1, cap = top speed) or the ground-velocity estimate."""
    noise = SensorNoise(0.3, math.radians(0.5), 0.02, math.radians(0.2))
    plant = PlantNode(1, P, InnerLoopGains(1500.0, 3000.0, 2.0), CURRENT, noise,
                      np.random.default_rng(seed), (0.0, 0.0, PSI, 0.0, 0.0, 0.0), 20_000, 5)
    model = SurgeResponse(1.0, 1.0, top_speed(P.X_u, P.X_uu, P.tau_u_max))
    m = plant.measurement()
    est, u_hat, errs = initial_observer_state(m.x_m, m.y_m), 0.0, []
    for k in range(round(T / DT)):
        u_d = command(k * DT)
        s = plant.truth
        vg = (s[3] * math.cos(s[2]) - s[4] * math.sin(s[2]) + CURRENT[0],
              s[3] * math.sin(s[2]) + s[4] * math.cos(s[2]) + CURRENT[1])
        if surge_input == "model":
            u_hat, u_in = surge_step(u_hat, u_d, model, DT)
        else:
            u_in = surge_from_ground_velocity(vg[0], vg[1], m.heading_rad, est[2], est[3])
        errs.append((k * DT, math.hypot(est[2] - CURRENT[0], est[3] - CURRENT[1])))
        est = observer_step(est, m.x_m, m.y_m, m.heading_rad, u_in, m.yaw_rate_rps, G, M, DT)
        m = plant.advance(Setpoint(plant.t_us, u_d, 0.0))
    return errs


def test_on_our_plant_the_model_finds_the_current_and_the_estimate_does_not():
    """The same on our plant (not exactly first order: a feed-forward inner loop with
    thrust limits, noisy sensors), on a straight line: 2 cm/s with the model after 60 s,
    the along-heading current (0.22 m/s) still missing without it."""
    model = [e for t, e in sil_plant_leg("model") if t >= 60.0]
    estimate = [e for t, e in sil_plant_leg("estimate") if t >= 60.0]
    assert np.mean(model) < 0.02 and np.percentile(model, 90) < 0.035
    assert min(estimate) > 0.18


# ---- the node --------------------------------------------------------------------------

def meas(k: int, x=0.0, surge=1.0) -> Measurement:
    return Measurement(k * 100_000, x, 0.0, 0.3, surge, 0.0)


def test_the_node_drives_its_surge_model_with_its_own_command():
    loaded = load_scenario(MAIN, ["observer.surge_input=model"])
    node = autopilot_node(loaded, 1)
    ref = autopilot_node(load_scenario(MAIN), 1)           # measured surge
    resp = node.cfg.surge_response
    assert resp == SurgeResponse(1.0, 1.0, top_speed(P.X_u, P.X_uu, P.tau_u_max))
    assert ref.cfg.surge_response is None and ref.surge_hat is None
    sp, _, _ = node.step(meas(0, surge=0.4), [])
    expected, _ = surge_step(0.4, sp.surge_mps, resp, DT)    # started from the measured surge
    assert node.surge_hat == pytest.approx(expected)
    prev = node.surge_hat
    sp, _, _ = node.step(meas(1, x=0.1, surge=9.0), [])      # the measured surge no longer used
    assert node.surge_hat == pytest.approx(surge_step(prev, sp.surge_mps, resp, DT)[0])
    # not commanded (a stock boat handed over): the observer takes the measured surge,
    # exactly as without the model, and the model restarts from it afterwards
    node.commanding = False
    ref.est = node.est
    ref.gamma, ref.gamma_dot, ref.tick = node.gamma, node.gamma_dot, node.tick
    node.step(meas(2, x=0.2, surge=0.7), [])
    ref.step(meas(2, x=0.2, surge=0.7), [])
    assert node.surge_hat is None and node.est == ref.est
    node.commanding = True
    sp, _, _ = node.step(meas(3, x=0.3, surge=0.8), [])
    assert node.surge_hat == pytest.approx(surge_step(0.8, sp.surge_mps, resp, DT)[0])
    # ticks not run (stale state): restarted from the measured surge
    sp, _, _ = node.step(meas(9, x=0.9, surge=0.5), [])
    assert node.surge_hat == pytest.approx(surge_step(0.5, sp.surge_mps, resp, DT)[0])
    # a non-finite sample never starts it
    node.commanding = False
    node.step(meas(10, x=1.0), [])
    node.commanding = True
    node.step(meas(11, x=1.1, surge=math.nan), [])
    assert math.isfinite(node.surge_hat)


def test_which_vehicles_use_the_model_and_with_what():
    top = top_speed(P.X_u, P.X_uu, P.tau_u_max)
    assert surge_response(load_scenario(MAIN), 1) is None                 # our plant: measured
    field = load_scenario(FIELD)
    assert field.scenario.ardupilot.water_speed == "model"
    assert surge_response(field, 2) == SurgeResponse(1.0, 1.0, min(top, 2.0))
    slow = load_scenario(FIELD, ["ardupilot.face_wp_speed_mps=1.2"])
    assert surge_response(slow, 1).cap_mps == 1.2                        # WP_SPEED below top speed
    for ws in ("estimate", "measured"):
        assert surge_response(load_scenario(FIELD, [f"ardupilot.water_speed={ws}"]), 1) is None
    own = load_scenario(FIELD, ["vehicles.1.surge_response.time_constant_s=2.5",
                                "vehicles.1.surge_response.cap_mps=1.4",
                                "observer.surge_gain=0.97"])
    assert surge_response(own, 2) == SurgeResponse(2.5, 0.97, 1.4)      # its own, then [observer]'s
    assert surge_response(own, 1) == SurgeResponse(1.0, 0.97, min(top, 2.0))
    every = load_scenario(MAIN, ["observer.surge_input=model", "observer.surge_cap_mps=1.3"])
    assert all(surge_response(every, i) == SurgeResponse(1.0, 1.0, 1.3) for i in (1, 2, 3))


@pytest.mark.parametrize("item, words", [
    ("observer.surge_time_constant_s=0", ["'observer.surge_time_constant_s' = 0", "greater than or equal to 0.01"]),
    ("observer.surge_time_constant_s=inf", ["'observer.surge_time_constant_s' = inf", "finite"]),
    ("observer.surge_time_constant_s=61", ["'observer.surge_time_constant_s' = 61", "less than or equal to 60"]),
    ("observer.surge_gain=3", ["'observer.surge_gain' = 3", "less than or equal to 2"]),
    ("observer.surge_gain=nan", ["'observer.surge_gain' = nan", "finite"]),
    ("observer.surge_cap_mps=-1", ["'observer.surge_cap_mps' = -1", "greater than 0"]),
    ("observer.surge_cap_mps=true", ["'observer.surge_cap_mps' = True", "valid number"]),
    ("observer.surge_cap_mps='2'", ["'observer.surge_cap_mps' = '2'", "valid number"]),
    ("observer.surge_input=guess", ["'observer.surge_input' = 'guess'", "'measured' or 'model'"]),
    ("ardupilot.water_speed=gps", ["'ardupilot.water_speed' = 'gps'", "'model', 'estimate' or 'measured'"]),
    ("vehicles.1.surge_response.time_constant_s=-2", ["'vehicles[1].surge_response.time_constant_s' = -2"]),
    ("vehicles.1.surge_response.gain=0.1", ["'vehicles[1].surge_response.gain' = 0.1", "0.5"]),
    ("vehicles.1.surge_response.cap_mps=25", ["'vehicles[1].surge_response.cap_mps' = 25", "20"]),
    ("vehicles.1.surge_response.colour=1", ["unknown key 'vehicles[1].surge_response.colour'",
                                            "cap_mps, gain, time_constant_s"]),
    ("vehicles.1.surge_response=3", ["'vehicles[1].surge_response' = 3", "dictionary"]),
])
def test_hostile_config_values_are_refused_naming_key_value_and_rule(item, words):
    with pytest.raises(ConfigError) as exc:
        load_scenario(FIELD, [item])
    for w in words:
        assert w in str(exc.value)


def test_a_resolved_scenario_with_a_boats_own_response_loads_back(tmp_path):
    import tomli_w
    loaded = load_scenario(FIELD, ["vehicles.2.surge_response.gain=1.02"])
    path = tmp_path / "resolved.toml"
    path.write_text(tomli_w.dumps(loaded.resolved_dict()))
    again = load_scenario(path)
    assert again.scenario.vehicles[2].surge_response.gain == 1.02
    assert again.scenario.vehicles[0].surge_response is None
    assert surge_response(again, 3).gain == 1.02


def test_a_short_paper_run_in_process_finds_the_current_without_the_water_speed():
    """Our plant standing in for a boat without a water-speed sensor (observer.surge_input
    = "model"), 120 s of the paper's mission: the current within 0.05 m/s, as with the
    measured surge (0.016 m/s)."""
    from conftest import run_paper
    metrics, _ = run_paper("strategy2-event", 1, "run.duration_s=120", "observer.surge_input=model")
    assert metrics["current_error_final_mps"] < 0.05


def test_the_table_tool_measures_and_groups_seeds():
    """tools/surge_observer_table.py: its numbers of a short in-process run (path speed on
    the straight legs near v_bar, the same broadcasts as metrics.json) and its rows."""
    from tools.surge_observer_table import fmt, run_inprocess, straight
    centre = load_scenario(MAIN).scenario.path.centre()
    g = np.array([0.0, 20.0, 139.0, 141.0, 200.0, 260.0])   # turn: 150-244 m
    assert straight(centre, g).tolist() == [True, True, True, False, False, True]
    r = run_inprocess(MAIN, ["run.duration_s=60", "observer.surge_input=model"])
    assert abs(r["path_speed_error"]) < 0.05 and r["broadcasts_total"] > 0
    assert r["current_error_final_mps"] < 0.1 and r["sim_time_s"] == 60.0
    from tools.surge_observer_table import ground_speed_loop
    from sil.vehicle.faces.sil import SilFace
    with ground_speed_loop():   # Rover's loop takes the along-heading current off itself:
        rover = run_inprocess(MAIN, ["run.duration_s=60", "observer.surge_input=model"])
    assert rover["current_error_final_mps"] > 0.15   # ... and the model then misses it
    assert SilFace.passive   # put back
    rows = [("ours", dict(r, water_speed="model", seed=s)) for s in (1, 2)]
    rows[1][1]["broadcasts_total"] = r["broadcasts_total"] + 2
    text = fmt(rows).splitlines()
    assert len(text) == 3 and "| 1,2 |" in text[2] and " ± 1" in text[2].split("|")[-2]

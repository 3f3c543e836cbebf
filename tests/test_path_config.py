"""[path] types waypoints and circle in scenario files: validation messages, the lane check
against every turn, and in-process runs on the example scenarios (configs/examples/)."""
from pathlib import Path

import pytest

from runtime.config import load_scenario
from runtime.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
MAIN = ROOT / "configs" / "paper" / "strategy2-event.toml"     # lanes 0, +10, -10 m
EXAMPLES = ROOT / "configs" / "examples"
WAYPOINTS = ['path.type="waypoints"', "path.waypoints_m=[[0, 0], [150, 0], [150, 150], [0, 150]]"]


def error(path, overrides):
    with pytest.raises(ConfigError) as exc:
        load_scenario(path, overrides)
    return str(exc.value)


@pytest.mark.parametrize("overrides, words", [
    (['path.type="waypoints"'], ["path.waypoints_m", "needs"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0]]"], ["path.waypoints_m", "at least 2"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0], [9, 9], [9, 9]]"],
     ["path.waypoints_m[2] = [9, 9]", "equals"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0], [150, 0], [0, 2]]"],
     ["path.waypoints_m[1] = [150, 0]", "less than 175 deg"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0], [150, 0], [150, 40], [0, 40]]"],
     ["path.waypoints_m[1]", "turn_radius_m <= 20.00"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0], [1, 2, 3]]"], ["path.waypoints_m[1]", "at most 2"]),
    (['path.type="waypoints"', "path.waypoints_m=[[0, 0], [nan, 2]]"], ["path.waypoints_m[1][0]", "finite"]),
    (["path.waypoints_m=[[0, 0], [10, 0]]"], ["path.waypoints_m", "path.type = 'lawnmower'"]),
    (['path.type="circle"', "path.laps=0"], ["path.laps"]),
    (['path.type="square"'], ["path.type", "waypoints", "circle"]),
])
def test_bad_paths_name_key_and_value(overrides, words):
    msg = error(MAIN, overrides)
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("overrides, d, ok", [
    (WAYPOINTS, 35.0, False),          # both corners turn to starboard: +d is inside
    (WAYPOINTS, -35.0, True),          # outside of every corner: any offset is regular
    (WAYPOINTS + ["path.turn_radius_m=40"], 39.9, True),
    (['path.type="circle"'], 30.0, False),
    (['path.type="circle"'], -45.0, True),
    (['path.type="circle"', "path.first_turn=-1"], -30.0, False),
    (['path.type="circle"', "path.first_turn=-1"], 45.0, True),
    ([], 30.0, False), ([], -30.0, False), ([], 29.9, True),   # the paper's lawn-mower
    (['path.type="line"'], 300.0, True),
])
def test_lane_offset_checked_against_every_turn(overrides, d, ok):
    args = overrides + [f"vehicles.2.lane_offset_m={d}"]
    if ok:
        assert load_scenario(MAIN, args).scenario.vehicles[2].lane_offset_m == d
        return
    msg = error(MAIN, args)
    for w in (f"vehicles[2].lane_offset_m = {d}", "vehicle id 3", "radius 30 m", "inside"):
        assert w in msg, msg


def test_circle_and_waypoint_centre_paths():
    circle = load_scenario(MAIN, ['path.type="circle"', "path.laps=2"]).scenario.path.centre()
    assert circle.length == pytest.approx(2 * 2 * 3.141592653589793 * 30.0)
    route = load_scenario(MAIN, WAYPOINTS).scenario.path.centre()
    assert route.at(0.0)[:2] == (0.0, 0.0) and route.at(route.length)[:2] == pytest.approx((0, 150))


@pytest.mark.parametrize("name", ["waypoints", "circle"])
def test_example_runs_follow_their_paths(name):
    """The example scenarios, in process, full length (~3 s each): every vehicle ends on
    its lane and the fleet in formation."""
    from sil.runner.inprocess import simulate
    from sil.results.outputs import analyse

    loaded = load_scenario(EXAMPLES / f"{name}.toml", ["run.seed=1"])
    result = simulate(loaded)
    _, m = analyse(loaded, result.recorder, mode="inprocess", wall_time_s=result.wall_time_s,
                   sim_time_s=result.sim_time_s, saturated_steps=result.saturated_steps,
                   plant_steps=result.plant_steps)
    assert result.sim_time_s == pytest.approx(loaded.scenario.run.duration_s)
    assert m["pf_error_final_m"] < 0.5
    assert m["formation_error_final_m"] < 1.5
    assert m["pf_error_final_m"] < m["pf_distance_sum_rms_m"] / 20     # it converged from afar

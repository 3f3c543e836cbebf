"""runtime.config and runtime.overrides: scenario schema, base chains, --set, error messages."""
from pathlib import Path

import pytest

from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.overrides import apply_overrides, parse_value

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper"
SIRENE = (ROOT / "configs" / "vehicles" / "sirene.toml").resolve()
MAIN = PAPER / "strategy2-event.toml"


def scenario(tmp_path, head="", n=3, edges="[[1, 2], [1, 3]]", name="s.toml", tail=""):
    vs = "".join(f'[[vehicles]]\nid = {i}\nmodel = "{SIRENE}"\n'
                 f"initial = {{ x_m = 0.0, y_m = {10.0 * i} }}\n" for i in range(1, n + 1))
    p = tmp_path / name
    p.write_text(f"{head}\n{vs}[topology]\nedges = {edges}\n{tail}\n")
    return p


def error(path, overrides=()):
    with pytest.raises(ConfigError) as exc:
        load_scenario(path, list(overrides))
    return str(exc.value)


@pytest.mark.parametrize("name, strategy, mode", [
    ("strategy1-event", 1, "event"), ("strategy2-event", 2, "event"),
    ("strategy2-continuous", 2, "continuous"), ("strategy2-periodic", 2, "periodic"),
])
def test_paper_scenarios_validate(name, strategy, mode):
    ls = load_scenario(PAPER / f"{name}.toml")
    s = ls.scenario
    assert (s.run.name, s.outer_loop.strategy, s.coordination.mode) == (name, strategy, mode)
    assert s.run.duration_s == 520.0 and s.outer_loop.delta_m == -3.0   # common.toml, the default
    assert [v.lane_offset_m for v in s.vehicles] == [0.0, 10.0, -10.0]
    assert s.neighbours_of() == {1: (2, 3), 2: (1,), 3: (1,)}
    assert all(m.m_u == 5540.0 for m in ls.models.values())
    assert all(p == SIRENE for p in ls.model_paths.values())
    assert all(Path(v["model"]).is_absolute() for v in ls.resolved_dict()["vehicles"])


def test_minimal_scenario_gets_defaults(tmp_path):
    s = load_scenario(scenario(tmp_path)).scenario
    assert s.run.plant_rate_hz == 50.0 and s.coordination.epsilon2_m == 1.0
    assert s.environment.current_mps == [0.2, 0.1]


@pytest.mark.parametrize("head, words", [
    ("foo = 1", ["unknown key 'foo'", "allowed here", "run", "vehicles"]),
    ("[run]\nsed = 1", ["unknown key 'run.sed'", "allowed here", "duration_s", "seed"]),
    ("[noise]\nposition = 0.1", ["'noise.position'", "position_m"]),
    ('[run]\nduration_s = "1.5"', ["'run.duration_s'", "'1.5'"]),
    ("[run]\nseed = 1.5", ["'run.seed'", "1.5", "integer"]),
    ("[outer_loop]\ndelta_m = 3.0", ["'outer_loop.delta_m'", "3.0", "less than 0"]),
    ("[noise]\nposition_m = -0.1", ["'noise.position_m'", "-0.1", "greater than or equal to 0"]),
    ("[coordination]\nmode = 'sometimes'", ["'coordination.mode'", "sometimes", "event"]),
    ("[observer]\nk_p_per_s = [1.0]", ["'observer.k_p_per_s'", "[1.0]"]),
    ("[run]\nplant_rate_hz = 45.0", ["run.plant_rate_hz = 45.0", "whole multiple", "10.0"]),
    ("[run]\nplant_rate_hz = 5.0", ["run.plant_rate_hz = 5.0", "whole multiple"]),
    ("[run]\nplant_rate_hz = 30.0", ["run.plant_rate_hz = 30.0", "microseconds"]),
    ("[coordination]\nmode = 'periodic'\nperiodic_rate_hz = 3.0", ["periodic_rate_hz", "3.0"]),
    ("[run]\nfleet_start_timeout_s = 0.0", ["'run.fleet_start_timeout_s'", "greater than 0"]),
    ("[run]\nfleet_start_timeout_s = 1e9", ["'run.fleet_start_timeout_s'", "less than or equal to 3600"]),
    ("[ardupilot]\nend_mode = 'DISARM'", ["'ardupilot.end_mode'", "DISARM", "HOLD"]),
])
def test_bad_values_name_key_and_value(tmp_path, head, words):
    msg = error(scenario(tmp_path, head))
    for w in words:
        assert w in msg


def test_unknown_key_inside_vehicle(tmp_path):
    msg = error(scenario(tmp_path), ["vehicles.1.colour=red"])
    assert "vehicles[1].colour" in msg and "lane_offset_m" in msg and "model" in msg


@pytest.mark.parametrize("n, edges, words", [
    (3, "[[1, 2]]", ["vehicles [3] have no neighbour"]),
    (3, "[[1, 2], [1, 4]]", ["edge [1, 4]", "[1, 2, 3]"]),
    (3, "[[1, 2], [2, 2], [1, 3]]", ["edge [2, 2]"]),
    (4, "[[1, 2], [3, 4]]", ["connected", "[[1, 2], [3, 4]]"]),
    (3, "[]", ["topology.edges"]),
])
def test_topology_errors(tmp_path, n, edges, words):
    msg = error(scenario(tmp_path, n=n, edges=edges))
    for w in words:
        assert w in msg


def test_duplicate_vehicle_ids(tmp_path):
    assert "not unique" in error(scenario(tmp_path), ["vehicles.2.id=1"])


@pytest.mark.parametrize("plant", [10.0, 20.0, 100.0])
def test_plant_rate_multiples_accepted(tmp_path, plant):
    assert load_scenario(scenario(tmp_path, f"[run]\nplant_rate_hz = {plant}")).scenario


def test_missing_file_directory_and_not_toml(tmp_path):
    assert "not found" in error(tmp_path / "nope.toml") and "nope.toml" in error(tmp_path / "nope.toml")
    assert "directory" in error(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nseed = ")
    assert "not valid TOML" in error(bad)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x00\xff\xfe\x00")
    assert "not a text file" in error(binary)


def test_missing_vehicle_model_names_vehicle(tmp_path):
    msg = error(scenario(tmp_path), ["vehicles.0.model=nowhere.toml"])
    assert "vehicles[0].model" in msg and "nowhere.toml" in msg and "not found" in msg


def test_base_chain_merges_tables_and_replaces_values(tmp_path):
    scenario(tmp_path, "[run]\nseed = 7\nduration_s = 30.0\n[environment]\ncurrent_mps = [0.3, 0.0]",
             name="parent.toml")
    (tmp_path / "mid.toml").write_text('base = "parent.toml"\n[run]\nduration_s = 40.0\n')
    child = tmp_path / "child.toml"
    child.write_text('base = "mid.toml"\n[run]\nname = "kid"\n[environment]\ncurrent_mps = [0.0, 0.1]\n')
    s = load_scenario(child).scenario
    assert (s.run.name, s.run.seed, s.run.duration_s) == ("kid", 7, 40.0)
    assert s.environment.current_mps == [0.0, 0.1] and len(s.vehicles) == 3


@pytest.mark.parametrize("base, words", [
    ('"missing.toml"', ["not found", "missing.toml"]),
    ("3", ["'base' = 3"]),
    ('"loop.toml"', ["'base'", "loop.toml"]),              # a cycle ends in an error
])
def test_base_errors(tmp_path, base, words):
    p = tmp_path / "loop.toml"
    p.write_text(f"base = {base}\n")
    msg = error(p)
    for w in words:
        assert w in msg


@pytest.mark.parametrize("text, value", [
    ("1.5", 1.5), ("3", 3), ("-2", -2), ("true", True), ("[0.2, 0.1]", [0.2, 0.1]),
    ('"text"', "text"), ("event", "event"), ("per_link", "per_link"), ("1e3", 1000.0),
    ("a b", "a b"),
])
def test_parse_value(text, value):
    out = parse_value(text)
    assert out == value and type(out) is type(value)


def test_apply_overrides_sets_nested_and_indexed_keys():
    data = {"run": {"seed": 1}, "vehicles": [{"lane_offset_m": 0.0}, {"lane_offset_m": 10.0}]}
    out = apply_overrides(data, ["run.seed=5", "vehicles.1.lane_offset_m=12",
                                 "coordination.mode=periodic", "environment.current_mps=[0.0, 0.3]"])
    assert out["run"]["seed"] == 5 and out["vehicles"][1]["lane_offset_m"] == 12
    assert out["coordination"] == {"mode": "periodic"}
    assert out["environment"]["current_mps"] == [0.0, 0.3]
    assert data["run"]["seed"] == 1 and data["vehicles"][1]["lane_offset_m"] == 10.0  # no mutation


@pytest.mark.parametrize("item, words", [
    ("run.seed", ["run.seed", "dotted.key=value"]),
    ("=3", ["dotted.key=value"]),
    ("run..seed=3", ["dotted.key=value"]),
    ("vehicles.3.lane_offset_m=1", ["vehicles.3", "0..2"]),
    ("vehicles.x.lane_offset_m=1", ["vehicles.x"]),
    ("topology.edges.5=[1, 2]", ["topology.edges", "list of 2"]),
])
def test_bad_overrides(item, words):
    with pytest.raises(ConfigError) as exc:
        load_scenario(MAIN, [item])
    for w in words:
        assert w in str(exc.value)


def test_overrides_apply_before_validation():
    s = load_scenario(MAIN, ["vehicles.1.lane_offset_m=12", "coordination.epsilon2_m=0.5",
                             "outer_loop.strategy=1"]).scenario
    assert s.vehicles[1].lane_offset_m == 12.0 and s.coordination.epsilon2_m == 0.5
    assert s.outer_loop.strategy == 1
    assert "'outer_loop.delta_m' = 3" in error(MAIN, ["outer_loop.delta_m=3"])
    assert "'run.seed' = 1.5" in error(MAIN, ["run.seed=1.5"])


def test_override_through_scalar_is_config_error():
    with pytest.raises(ConfigError):
        load_scenario(MAIN, ["run.seed.x=1"])


@pytest.mark.parametrize("item", ["vehicles.0.initial.x_m=nan", "vehicles.0.initial.gamma_m=inf",
                                  "environment.current_mps=[nan, 0.0]"])
def test_non_finite_values_rejected(item):
    with pytest.raises(ConfigError):
        load_scenario(MAIN, [item])


def test_vehicle_model_directory_is_config_error(tmp_path):
    with pytest.raises(ConfigError):
        load_scenario(MAIN, [f'vehicles.0.model="{tmp_path}"'])


def test_a_vehicle_may_have_its_own_hosts_and_the_rest_keep_the_fleets(tmp_path):
    """One file for every host: boat 2's flight controller and companion computer are
    elsewhere; the others' addresses come from [endpoints]."""
    from runtime.endpoints import autopilot_address, autopilot_clock_address, plant_address
    scn = load_scenario(scenario(tmp_path, "[endpoints]\nplant_host = '127.0.0.1'\nbase_port = 20000"),
                        ["vehicles.1.plant_host=10.77.0.12", "vehicles.1.autopilot_host=boat-2.local"]
                        ).scenario
    assert plant_address(scn, 2) == ("10.77.0.12", 20020)
    assert autopilot_address(scn, 2) == ("boat-2.local", 20021)
    assert autopilot_clock_address(scn, 2) == ("boat-2.local", 20022)
    assert plant_address(scn, 1) == ("127.0.0.1", 20010)
    assert autopilot_address(scn, 3) == ("127.0.0.1", 20031)


@pytest.mark.parametrize("item", ["vehicles.0.plant_host=10.0.0.1; rm -rf /",
                                  "vehicles.0.autopilot_host=a b", "endpoints.router_host=",
                                  "endpoints.plant_host=" + "a" * 300, "vehicles.0.plant_host=1"])
def test_a_hostile_host_is_refused_at_load_naming_the_key(tmp_path, item):
    key = item.split("=")[0].replace("vehicles.0.", "vehicles[0].")
    msg = error(scenario(tmp_path), [item])
    assert key in msg or key.split(".")[-1] in msg

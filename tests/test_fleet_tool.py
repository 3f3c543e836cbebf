"""tools/fleet.py: generated fleets load, validate and have the asked topology."""
import sys
from pathlib import Path

import pytest
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
from fleet import edges, fleet_scenario, main  # noqa: E402

from runtime.config import load_scenario  # noqa: E402


@pytest.mark.parametrize("n,topology", [(2, "chain"), (5, "ring"), (8, "chain"), (64, "star")])
def test_generated_fleet_validates(tmp_path, n, topology):
    f = tmp_path / "fleet.toml"
    with f.open("wb") as fh:
        tomli_w.dump(fleet_scenario(n, topology), fh)
    scn = load_scenario(f).scenario
    assert sorted(v.id for v in scn.vehicles) == list(range(1, n + 1))
    offsets = [v.lane_offset_m for v in scn.vehicles]
    assert max(abs(d) for d in offsets) < scn.path.turn_radius_m
    assert len(set(offsets)) == n


def test_topologies_are_connected_and_sized():
    assert len(edges(8, "chain")) == 7 and len(edges(8, "ring")) == 8
    assert [1, 8] in edges(8, "ring") and all(e[0] == 1 for e in edges(8, "star"))
    with pytest.raises(ValueError, match="topology"):
        edges(4, "mesh")


def test_hostile_fleet_size_is_refused(tmp_path, capsys):
    assert main(["--vehicles", "300", "--out", str(tmp_path / "x.toml")]) == 2
    assert "2..254" in capsys.readouterr().err and not (tmp_path / "x.toml").exists()


def test_turn_radius_option_and_hostile_radius(tmp_path, capsys):
    out = tmp_path / "gentle.toml"
    assert main(["--vehicles", "5", "--turn-radius", "60", "--out", str(out)]) == 0
    scn = load_scenario(out).scenario
    assert scn.path.turn_radius_m == 60.0 and max(abs(v.lane_offset_m) for v in scn.vehicles) == 20.0
    for bad in ("-5", "0", "nan"):
        assert main(["--vehicles", "5", "--turn-radius", bad, "--out", str(tmp_path / "x.toml")]) == 2
    assert "--turn-radius" in capsys.readouterr().err and not (tmp_path / "x.toml").exists()


def test_a_fleet_of_254_vehicles_runs_and_255_is_refused(tmp_path):
    """Every MAVLink system id but the ground station's (255) can be a vehicle."""
    from runtime.errors import ConfigError
    from sil.runner.inprocess import simulate
    data = fleet_scenario(254, "chain")
    path = tmp_path / "f254.toml"
    path.write_bytes(tomli_w.dumps(data).encode())
    loaded = load_scenario(path, ["run.duration_s=0.5"])
    result = simulate(loaded)
    assert result.status == "completed" and result.recorder.whole_ticks(254) == 5
    extra = dict(data["vehicles"][-1], id=255)
    path.write_bytes(tomli_w.dumps(dict(data, vehicles=data["vehicles"] + [extra])).encode())
    with pytest.raises(ConfigError, match="vehicles"):
        load_scenario(path)
    data["vehicles"][0]["id"] = 255
    path.write_bytes(tomli_w.dumps(data).encode())
    with pytest.raises(ConfigError, match="254"):
        load_scenario(path)

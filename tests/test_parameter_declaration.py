"""Each flight-controller parameter is declared once (sil/vehicle/firmware/parameters.py),
and both readers enforce that one range: the scenario schema (runtime/config_params.py)
and the vehicle-file loader refuse at load, naming the key, what the parameter table
refuses over MAVLink (PARAM_SET), bound by bound; hostile values (NaN, inf, 1e300, a
string) are refused by both. Driven by the declaration: a new parameter is tested too."""
from __future__ import annotations

import math
import time
import tomllib

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from comms.mavlink_vehicle import PARAM_TYPES, ParamRequest, VehicleCodec, parse_request
from runtime.config import Scenario, load_scenario
from runtime.config_params import key_default
from runtime.errors import ConfigError
from runtime.vehicle import vehicle_from_mapping
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.parameters import BY_NAME, PARAMETERS, Parameter
from sil.vehicle.firmware.params import float32
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.server import VehicleServer

from conftest import ROOT, PAPER

SCENARIO = PAPER / "strategy2-event.toml"
SIRENE = ROOT / "configs" / "vehicles" / "sirene.toml"
FACES = {"sil": [],
         "ardupilot": ["vehicles.0.profile=ardupilot", "mavlink.vehicle_type=surface_boat"]}
HOSTILE = [math.nan, math.inf, -math.inf, 1e300, -1e300, "abc", "1.0"]
KEYED = [p for p in PARAMETERS if p.key]
MODELLED = [p for p in PARAMETERS if p.model_key]


def _id(p: Parameter) -> str:
    return p.name


def outside(p: Parameter) -> list[float]:
    """The values nearest each bound that are outside the range, for the schema (float64)
    and for the table (float32) alike: an INT32's next whole numbers, a REAL32's next
    float32 beyond the float32 image of the bound."""
    if p.kind == "INT32":
        return [p.low - 1, p.high + 1]
    low = float(np.nextafter(np.float32(p.low), np.float32(-np.inf)))
    high = float(np.nextafter(np.float32(p.high), np.float32(np.inf)))
    assert low < p.low and float32(low) < float32(p.low)
    assert high > p.high and float32(high) > float32(p.high)
    return [low, high]


# ---- the schema ---------------------------------------------------------------------

def _set(p: Parameter, value) -> tuple[list[str], str]:
    """Overrides that give ``p``'s key ``value`` (vehicles.id: the third vehicle's), and
    the key as a load error names it."""
    section, _, field = p.key.partition(".")
    if section == "vehicles":
        return [f"vehicles.2.{field}={value!r}"], f"vehicles[2].{field}"
    text = f'"{value}"' if isinstance(value, str) else repr(value)
    return [f"{p.key}={text}"], p.key


def _valid_with(p: Parameter, value) -> list[str]:
    """Overrides that make a scenario with ``p``'s key at ``value`` valid otherwise."""
    if p.key == "vehicles.id":          # three distinct ids around ``value``, a star on the first
        ids = [value, value + 1, value + 2] if value < 128 else [value - 2, value - 1, value]
        return [f"vehicles.{k}.id={i}" for k, i in enumerate(ids)] + \
            [f"topology.edges=[[{ids[0]}, {ids[1]}], [{ids[0]}, {ids[2]}]]"]
    overrides, _ = _set(p, value)
    if p.key == "firmware.heartbeat_timeout_s":   # the timeout must span 2 heartbeats
        overrides.append("mavlink.heartbeat_hz=10.0")
    return overrides


def _refused(p: Parameter, value) -> str:
    overrides, shown = _set(p, value)
    with pytest.raises(ConfigError) as exc:
        load_scenario(SCENARIO, overrides)
    text = str(exc.value)
    assert f"'{shown}' = " in text, text
    return text


@pytest.mark.parametrize("p", KEYED, ids=_id)
def test_the_schema_refuses_just_outside_each_bound_and_takes_the_bounds(p):
    for value in outside(p):
        _refused(p, int(value) if p.kind == "INT32" else value)
    if p.choices:   # the key names the value: every choice is taken, nothing else
        _refused(p, "land")
        for choice in p.choices:
            assert load_scenario(SCENARIO, _set(p, choice)[0])
        return
    for value in (p.low, p.high):
        scn = load_scenario(SCENARIO, _valid_with(p, value)).scenario
        section, _, field = p.key.partition(".")
        held = scn.vehicles if section == "vehicles" else [getattr(scn, section)]
        assert value in [getattr(h, field) for h in held]


@pytest.mark.parametrize("p", KEYED, ids=_id)
@pytest.mark.parametrize("value", HOSTILE, ids=repr)
def test_the_schema_refuses_hostile_values(p, value):
    _refused(p, value)


@pytest.mark.parametrize("p", KEYED, ids=_id)
def test_a_key_is_of_its_parameter_with_its_default(p):
    section, _, field = p.key.partition(".")
    model = Scenario.model_fields[section].annotation
    model = getattr(model, "__args__", [model])[0]          # vehicles: list[VehicleCfg]
    info = model.model_fields[field]
    if p.default is None:
        assert info.is_required()
    else:
        assert info.default == key_default(p)
    shared = [q for q in PARAMETERS if q.key == p.key]     # SYSID_THISMAV, MAV_SYSID
    assert {(q.kind, q.low, q.high, q.choices) for q in shared} == \
        {(p.kind, p.low, p.high, p.choices)}


def _sirene_with(key: str, value) -> dict:
    data = tomllib.loads(SIRENE.read_text())
    data[key] = value
    return data


@pytest.mark.parametrize("p", MODELLED, ids=_id)
def test_the_vehicle_file_holds_its_keys_to_the_declared_range(p):
    for value in [*outside(p), *HOSTILE]:
        with pytest.raises(ConfigError) as exc:
            vehicle_from_mapping(_sirene_with(p.model_key, value))
        assert f"'{p.model_key}' = " in str(exc.value)
    for value in (p.low, p.high):
        vehicle_from_mapping(_sirene_with(p.model_key, value))


# ---- the parameter table, through the MAVLink PARAM service ----------------------------

def _server(face: str):
    fc = flight_controller(load_scenario(SCENARIO, FACES[face]), 1)
    codecs = {n: VehicleCodec(1, 1, "surface_boat") for n in ("companion", "gcs")}
    rates = {"companion": StreamRates({"HEARTBEAT": 1.0}), "gcs": StreamRates({"ATTITUDE": 4.0})}
    return VehicleServer(fc, codecs, rates, wall=time.monotonic), fc


def _param_set(server, name: str, value, kind: str) -> None:
    """A ground station's PARAM_SET as it arrives (encoded, parsed) when a float32 can
    carry ``value``; otherwise (1e300, a string) the request as the service takes it."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number and (not math.isfinite(value) or math.isfinite(float32(value))):
        m = mav.MAVLink(None, 255, 190)
        msg = mav.MAVLink(None).parse_char(
            m.param_set_encode(1, 1, name.encode(), value, PARAM_TYPES[kind]).pack(m))
        request = parse_request(msg)
    else:
        request = ParamRequest("set", name, -1, value, PARAM_TYPES[kind])
    server.handle("gcs", request, (255, 190), 1.0)


@pytest.mark.parametrize("face", FACES)
def test_the_table_is_the_declaration(face):
    """A face's table: its declared parameters in their order, with their ranges (a
    fixed one's range is its start value), starting at the scenario's values."""
    _, fc = _server(face)
    t = fc.params
    assert t.names() == [p.name for p in PARAMETERS if face in p.faces]
    for name in t.names():
        p, spec = BY_NAME[name], t.spec(name)
        assert (spec.kind, spec.unit, spec.description) == (p.kind, p.unit, p.text)
        assert (spec.low, spec.high) == ((spec.default,) * 2 if p.fixed else (p.low, p.high))
        if p.default is not None and p.key == "":
            assert spec.default == p.default


def _table_params(face: str):
    return [(face, p) for p in PARAMETERS if face in p.faces]


ALL = [fp for face in FACES for fp in _table_params(face)]


@pytest.mark.parametrize("face, p", ALL, ids=[f"{f}-{p.name}" for f, p in ALL])
def test_param_set_refuses_just_outside_each_bound_and_takes_the_bounds(face, p):
    server, fc = _server(face)
    before = fc.params.values()
    for value in outside(p):
        _param_set(server, p.name, value, p.kind)
        assert fc.params.values() == before and fc.params.changes == []
    if p.fixed:      # read-only: any other value is refused too
        _param_set(server, p.name, before[p.name] + 1, p.kind)
        assert fc.params.values() == before and fc.params.changes == []
        return
    for value in (p.low, p.high):
        _param_set(server, p.name, value, p.kind)
        assert fc.params.get(p.name) == float32(value)


@pytest.mark.parametrize("face, p", ALL, ids=[f"{f}-{p.name}" for f, p in ALL])
def test_param_set_refuses_hostile_values(face, p):
    server, fc = _server(face)
    before = fc.params.values()
    for value in HOSTILE:
        _param_set(server, p.name, value, p.kind)
        assert fc.params.values() == before and fc.params.changes == [], value
        assert not fc.params.set(p.name, value, 1.0, "test").ok

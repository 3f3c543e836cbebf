"""sil.vehicle.firmware.params: spec validation, float32 storage, refused and recorded sets."""
import math
import struct

import pytest

from sil.vehicle.firmware.params import ParamChange, ParamSpec, ParamTable, SetResult, float32

SPECS = [
    ParamSpec("FS_SP_TIMEOUT", "REAL32", 1.0, 0.1, 10.0, "s", "setpoint timeout"),
    ParamSpec("FS_ACTION", "INT32", 0, 0, 1, "", "0 hold, 1 disarm"),
    ParamSpec("CRUISE_SPEED", "REAL32", 1.1, 0.0, 3.0, "m/s", "cruise speed"),
    ParamSpec("SYSID_THISMAV", "INT32", 1, 1, 100, "", "MAVLink system id"),
    ParamSpec("TURN_GAIN", "REAL32", 0.2, 0.0, 0.3, "1/s", "float32(0.3) > 0.3"),
]


def table():
    return ParamTable(SPECS)


def assert_text(text):
    assert text.isascii() and text.isprintable() and len(text) <= 50


def test_float32_rounds_like_ieee_single():
    assert float32(0.1) == struct.unpack("<f", struct.pack("<f", 0.1))[0] != 0.1
    assert float32(1.5) == 1.5
    assert float32(1e39) == math.inf and float32(-1e300) == -math.inf
    assert math.isnan(float32(math.nan))


def test_order_index_and_lookup():
    t = table()
    assert t.names() == [s.name for s in SPECS] and len(t) == 5
    assert [t.index(n) for n in t.names()] == [0, 1, 2, 3, 4]
    assert t.spec("FS_ACTION") is SPECS[1]
    assert "FS_ACTION" in t and "NOPE" not in t
    for fn in (t.index, t.spec, t.get):
        with pytest.raises(KeyError):
            fn("NOPE")


def test_values_start_at_float32_default():
    t = table()
    assert t.get("CRUISE_SPEED") == float32(1.1) != 1.1
    assert t.values() == {s.name: float32(s.default) for s in SPECS}
    assert list(t.values()) == t.names()
    assert t.changes == []


@pytest.mark.parametrize("name, value, text, reason", [
    ("NOPE", 1.0, "Unknown parameter NOPE", "unknown"),
    ("FS_SP_TIMEOUT", math.nan, "FS_SP_TIMEOUT: value not finite", "not_finite"),
    ("FS_SP_TIMEOUT", math.inf, "FS_SP_TIMEOUT: value not finite", "not_finite"),
    ("FS_SP_TIMEOUT", -math.inf, "FS_SP_TIMEOUT: value not finite", "not_finite"),
    ("FS_SP_TIMEOUT", 1e30, "FS_SP_TIMEOUT: 1e+30 out of range 0.1..10", "out_of_range"),
    ("FS_SP_TIMEOUT", 1e300, "FS_SP_TIMEOUT: 1e+300 out of range 0.1..10", "out_of_range"),
    ("FS_SP_TIMEOUT", 0.05, "FS_SP_TIMEOUT: 0.05 out of range 0.1..10", "out_of_range"),
    ("FS_SP_TIMEOUT", 10.001, "FS_SP_TIMEOUT: 10.001 out of range 0.1..10", "out_of_range"),
    ("SYSID_THISMAV", 9000, "SYSID_THISMAV: 9000 out of range 1..100", "out_of_range"),
    ("SYSID_THISMAV", 0, "SYSID_THISMAV: 0 out of range 1..100", "out_of_range"),
    ("SYSID_THISMAV", 2.5, "SYSID_THISMAV: 2.5 is not a whole number", "not_whole"),
    ("FS_ACTION", 0.999, "FS_ACTION: 0.999 is not a whole number", "not_whole"),
    ("FS_SP_TIMEOUT", "abc", "FS_SP_TIMEOUT: value not a number", "not_a_number"),
])
def test_refused_set_changes_nothing(name, value, text, reason):
    t = table()
    before = t.values()
    res = t.set(name, value, 3.0, "gcs")
    assert not res.ok and res.text == text and res.reason == reason
    assert_text(res.text)
    assert t.values() == before and t.changes == []
    if name in t:
        assert res.value == before[name]
    else:
        assert math.isnan(res.value)


def test_unknown_name_text_is_clipped_ascii():
    res = table().set("X" * 80 + "\u00e9", 1.0, 0.0, "gcs")
    assert not res.ok
    assert_text(res.text)


@pytest.mark.parametrize("name, value, stored", [
    ("FS_SP_TIMEOUT", 2.5, 2.5),
    ("FS_SP_TIMEOUT", 0.3, float32(0.3)),
    ("FS_SP_TIMEOUT", 0.1, float32(0.1)),          # low bound itself
    ("FS_SP_TIMEOUT", float32(0.1), float32(0.1)),  # its float32 image, as a GCS echoes it
    ("FS_SP_TIMEOUT", 10.0, 10.0),
    ("TURN_GAIN", 0.3, float32(0.3)),               # high bound, float32(0.3) > 0.3
    ("TURN_GAIN", float32(0.3), float32(0.3)),
    ("CRUISE_SPEED", 0.0, 0.0),
    ("FS_ACTION", 1, 1.0),
    ("SYSID_THISMAV", 100.0, 100.0),
])
def test_accepted_set_is_float32_and_recorded(name, value, stored):
    t = table()
    old = t.get(name)
    res = t.set(name, value, 4.5, "gcs")
    assert res == SetResult(True, stored, res.text) and res.ok
    assert_text(res.text)
    assert t.get(name) == stored and type(t.get(name)) is float
    assert t.changes == [ParamChange(4.5, name, old, stored, "gcs")]


def test_equal_set_is_ok_and_not_recorded():
    t = table()
    assert t.set("CRUISE_SPEED", 1.1, 1.0, "gcs").ok      # float32(1.1) == current value
    assert t.set("SYSID_THISMAV", 1, 1.0, "gcs").ok
    assert t.changes == []


def test_changes_accumulate_with_old_new_and_source():
    t = table()
    t.set("SYSID_THISMAV", 7, 1.0, "config")
    t.set("SYSID_THISMAV", 9000, 2.0, "gcs")             # refused: not recorded
    t.set("SYSID_THISMAV", 8, 3.0, "gcs")
    assert t.changes == [ParamChange(1.0, "SYSID_THISMAV", 1.0, 7.0, "config"),
                         ParamChange(3.0, "SYSID_THISMAV", 7.0, 8.0, "gcs")]
    assert t.get("SYSID_THISMAV") == 8.0


@pytest.mark.parametrize("bad", [
    ParamSpec("fs_lower", "REAL32", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("A" * 17, "REAL32", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("", "REAL32", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("FS-DASH", "REAL32", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("FS_\u00c9", "REAL32", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("FS_KIND", "UINT8", 1.0, 0.0, 2.0, "", ""),
    ParamSpec("FS_HIGH", "REAL32", 3.0, 0.0, 2.0, "", ""),
    ParamSpec("FS_LOW", "REAL32", -1.0, 0.0, 2.0, "", ""),
    ParamSpec("FS_NAN", "REAL32", math.nan, 0.0, 2.0, "", ""),
    ParamSpec("FS_INF", "REAL32", 1.0, 0.0, math.inf, "", ""),
    ParamSpec("FS_INT", "INT32", 1.5, 0.0, 2.0, "", ""),
    ParamSpec("FS_INT_BOUND", "INT32", 1, 0.5, 2.0, "", ""),
])
def test_spec_validation(bad):
    with pytest.raises(ValueError):
        ParamTable([*SPECS, bad])


def test_duplicate_names_refused():
    with pytest.raises(ValueError, match="duplicate"):
        ParamTable([*SPECS, SPECS[0]._replace(description="again")])


def test_names_at_most_16_chars():
    t = ParamTable([*SPECS, ParamSpec("A" * 16, "REAL32", 0.0, 0.0, 1.0, "", "")])
    assert all(len(n) <= 16 and n.isascii() for n in t.names())

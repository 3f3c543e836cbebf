"""The SIL vehicle's parameter table, as a GCS reads and sets it over MAVLink. Its specs
are the parameter declaration's (sil/vehicle/firmware/parameters.py, through
sil/vehicle/flight_controller.py); these rules hold for any spec.

Pure: time is the ``t_s`` argument [s of sim time]; no I/O, no clock.

Rules:

- A spec is valid when its name is 1..16 chars of [A-Z0-9_] and unique, its kind is
  "REAL32" or "INT32", low <= default <= high (all finite) and, for INT32, default,
  low and high are whole numbers. Otherwise ``ParamTable`` raises ValueError.
- Values are held as IEEE float32 (PARAM_VALUE carries float32); they start at
  float32(default).
- set() refuses an unknown name, a value that is not a number (a string, a bool), a
  non-finite value, a non-whole INT32 value, and a value outside [low, high]; a
  refused set changes nothing and records nothing; its ``reason`` says which rule:
  "unknown", "not_a_number", "not_finite", "not_whole", "out_of_range". The range
  test compares float32 values, so the float32 image of a bound (what a GCS echoes
  back) is inside the range.
- An accepted set stores float32(value) and records a ParamChange if the stored value
  changed; setting the current value is accepted and records nothing.
- Texts are ASCII, at most 50 chars (they become STATUSTEXTs).
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple, Sequence

from sil.vehicle.firmware.state import status_text as _text

KINDS = ("REAL32", "INT32")
NAME_MAX = 16            # MAVLink param_id length [chars]
_NAME_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")


class ParamSpec(NamedTuple):
    name: str         # <= 16 ASCII chars, [A-Z0-9_]
    kind: str         # "REAL32" | "INT32" (MAVLink param types; INT32 values are whole)
    default: float
    low: float        # inclusive range
    high: float
    unit: str
    description: str


class SetResult(NamedTuple):
    ok: bool
    value: float  # the value held after the call (NaN for an unknown name)
    text: str     # ASCII, <= 50 chars
    reason: str = ""   # a refusal's rule (module doc); "" when accepted


class ParamChange(NamedTuple):
    t_s: float    # sim time of the change [s]
    name: str
    old: float
    new: float
    source: str   # who set it, e.g. "gcs", "config"


def float32(x: float) -> float:
    """Round to the nearest IEEE float32; beyond the float32 range -> +-inf, NaN stays NaN."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def _is_whole(x: float) -> bool:
    return math.isfinite(x) and float(x).is_integer()


def spec_problem(spec: ParamSpec) -> str | None:
    """Why a spec is invalid (see the module rules), or None."""
    name = spec.name
    if not (isinstance(name, str) and 1 <= len(name) <= NAME_MAX and set(name) <= _NAME_CHARS):
        return f"name {name!r}: 1..{NAME_MAX} chars of A-Z, 0-9, _"
    if spec.kind not in KINDS:
        return f"{name}: kind {spec.kind!r} not in {KINDS}"
    bounds = (spec.default, spec.low, spec.high)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in bounds):
        return f"{name}: default, low and high must be finite numbers"
    if not spec.low <= spec.default <= spec.high:
        return f"{name}: default {spec.default} outside [{spec.low}, {spec.high}]"
    if spec.kind == "INT32" and not all(_is_whole(v) for v in bounds):
        return f"{name}: INT32 default, low and high must be whole numbers"
    return None


class ParamTable:
    """Named float32 values with ranges; the index order is the spec order."""

    def __init__(self, specs: Sequence[ParamSpec]):
        self._specs: dict[str, ParamSpec] = {}
        for spec in specs:
            problem = spec_problem(spec)
            if problem is None and spec.name in self._specs:
                problem = f"duplicate parameter name {spec.name!r}"
            if problem is not None:
                raise ValueError(problem)
            self._specs[spec.name] = spec
        self._index = {name: i for i, name in enumerate(self._specs)}
        self._values = {name: float32(s.default) for name, s in self._specs.items()}
        self.changes: list[ParamChange] = []

    def names(self) -> list[str]:
        """Parameter names in spec order (the index order of PARAM_VALUE)."""
        return list(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def index(self, name: str) -> int:
        """Position of ``name`` in spec order; KeyError if unknown."""
        return self._index[name]

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name``; KeyError if unknown."""
        return self._specs[name]

    def get(self, name: str) -> float:
        """The current (float32) value of ``name``; KeyError if unknown."""
        return self._values[name]

    def values(self) -> dict[str, float]:
        """A copy of all current values, in spec order."""
        return dict(self._values)

    def _refusal(self, spec: ParamSpec, value: float) -> tuple[str, str] | None:
        """(reason, text) of a refused value, or None."""
        name = spec.name
        if not math.isfinite(value):
            return "not_finite", f"{name}: value not finite"
        if spec.kind == "INT32" and not float(value).is_integer():
            return "not_whole", f"{name}: {value:g} is not a whole number"
        if not float32(spec.low) <= float32(value) <= float32(spec.high):
            return "out_of_range", f"{name}: {value:g} out of range {spec.low:g}..{spec.high:g}"
        return None

    def set(self, name: str, value: float, t_s: float, source: str) -> SetResult:
        """Set ``name`` to float32(value) at t_s [s] on behalf of ``source``; see the rules."""
        spec = self._specs.get(name)
        if spec is None:
            return SetResult(False, math.nan, _text(f"Unknown parameter {name}"), "unknown")
        try:
            if isinstance(value, (str, bytes, bytearray, bool)):   # no "1.5", no True
                raise TypeError(value)
            value = float(value)
        except (TypeError, ValueError):
            return SetResult(False, self._values[name], _text(f"{name}: value not a number"),
                             "not_a_number")
        refusal = self._refusal(spec, value)
        if refusal is not None:
            return SetResult(False, self._values[name], _text(refusal[1]), refusal[0])
        old, new = self._values[name], float32(value)
        if new != old:
            self._values[name] = new
            self.changes.append(ParamChange(t_s, name, old, new, source))
        return SetResult(True, new, _text(f"{name} set to {new:g}"))

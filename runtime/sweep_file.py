"""The sweep file (``cpf sweep --file sweep.toml``): what runs, in a small TOML file.

    scenario = "../configs/paper/strategy2-event.toml"   # relative to this file
    mode = "inprocess"                  # or "lockstep" (default inprocess)
    seeds = "1-20"                      # or [1, 2, 5], or 7
    duration_s = 120.0                  # optional: run.duration_s of every run
    set = { "outer_loop.k_x_mps" = 0.4 }   # optional: overrides of every run
    [grid]                              # optional: every combination of these values
    coordination.epsilon2_m = [0.1, 0.5, 1.0]
    [[points]]                          # optional: override sets (each x the grid)
    coordination.mode = "event"
    [[points]]
    coordination.mode = "periodic"

Dotted keys may be written as nested tables (TOML reads ``a.b = 1`` as ``{a = {b = 1}}``);
either way they become the dotted keys of ``--set``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from runtime.errors import ConfigError
from runtime.files import read_toml, resolved
from runtime.overrides import parse_value


class SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    scenario: str
    mode: Literal["inprocess", "lockstep"] | None = None
    seeds: str | Annotated[int, Field(ge=0)] | Annotated[list[Annotated[int, Field(ge=0)]],
                                                         Field(min_length=1)]
    duration_s: Annotated[float, Field(gt=0, le=1e6)] | None = None
    set: dict[str, Any] = {}
    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = {}
    points: list[Annotated[dict[str, Any], Field(min_length=1)]] = []


def toml_text(value) -> str:
    """A TOML value as the text ``--set`` reads back to the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        if value and value == value.strip() and parse_value(value) == value:
            return value                                    # a bare word: event, periodic
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f'"{k}" = {toml_text(v)}' for k, v in value.items()) + "}"
    return str(value)                                       # dates: TOML text as is


def flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """{a: {b: 1}} -> {"a.b": 1}; nested tables become dotted keys."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_sweep_file(path: Path) -> dict:
    """{scenario: Path, mode, seeds: text, duration_s, set: [(k, text)], grid: [(k, [texts])],
    points: [((k, text), ...)]} from a sweep file, or ConfigError naming the key."""
    path = Path(path)
    raw = read_toml(path, "sweep file")        # the file rules: runtime/files.py
    for name in ("set", "grid"):
        if isinstance(raw.get(name), dict):
            raw[name] = flatten(raw[name])
    if isinstance(raw.get("points"), list):
        raw["points"] = [flatten(p) if isinstance(p, dict) else p for p in raw["points"]]
    try:
        f = SweepFile.model_validate(raw)
    except ValidationError as exc:
        from runtime.config_errors import format_validation_error
        raise ConfigError(format_validation_error(exc, SweepFile), source=str(path)) from None
    seeds = f.seeds if isinstance(f.seeds, str) else ",".join(
        str(s) for s in ([f.seeds] if isinstance(f.seeds, int) else f.seeds))
    grid = []
    for key, values in f.grid.items():
        texts = [toml_text(v) for v in values]
        if len(set(texts)) != len(texts):
            raise ConfigError(f"grid.{key}: a value is listed twice", source=str(path))
        grid.append((key, texts))
    return {"scenario": resolved(path.parent / f.scenario), "mode": f.mode, "seeds": seeds,
            "duration_s": f.duration_s,
            "set": [(k, toml_text(v)) for k, v in f.set.items()],
            "grid": grid,
            "points": [tuple((k, toml_text(v)) for k, v in p.items()) for p in f.points]}

"""Reading scenario files (TOML): parse errors as ConfigError, ``base`` inheritance and
the one-length rule of a run.

``base = "other.toml"`` (relative to the file) merges a parent scenario: tables
merge key by key, anything else is replaced. Vehicle model paths are anchored to
the file that names them.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

from runtime.errors import ConfigError


def read_toml(path: Path) -> dict:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"scenario file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"scenario path is a directory, not a TOML file: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a text file (TOML expected)") from None


def merge(base: dict, child: dict) -> dict:
    out = dict(base)
    for k, v in child.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _anchor_model_paths(data: dict, folder: Path) -> None:
    """Vehicle model paths are relative to the file that names them."""
    for v in data.get("vehicles", []) if isinstance(data.get("vehicles"), list) else []:
        if isinstance(v, dict) and isinstance(v.get("model"), str):
            v["model"] = str((folder / v["model"]).resolve())


def read_with_base(path: Path, depth: int = 0) -> dict:
    data = read_toml(path)
    _anchor_model_paths(data, path.parent)
    parent = data.pop("base", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or depth > 8:
        raise ConfigError(f"'base' = {parent!r}: must name a TOML file (at most 8 levels)",
                          source=str(path))
    base = read_with_base((path.parent / parent).resolve(), depth + 1)
    _one_length(base, [f"run.{k}=" for k in _RUN_LENGTH if k in (data.get("run") or {})]
                if isinstance(data.get("run"), dict) else [])
    return merge(base, data)



_RUN_LENGTH = ("duration_s", "max_duration_s")


def _one_length(data: dict, overrides) -> None:
    """A run's length given by an override (``--set``, ``cpf run --duration``, a sweep's
    ``duration_s``), or by a file over its ``base``, replaces the other choice: giving
    run.duration_s drops an inherited run.max_duration_s, and giving run.max_duration_s
    (a run until the path end) drops an inherited run.duration_s. Both in one file, or
    both overridden, stay an error (RunCfg)."""
    keys = {str(o).partition("=")[0].strip() for o in overrides}
    run = data.get("run")
    if not isinstance(run, dict):
        return
    for given, other in (("duration_s", "max_duration_s"), ("max_duration_s", "duration_s")):
        if f"run.{given}" in keys and f"run.{other}" not in keys:
            run.pop(other, None)

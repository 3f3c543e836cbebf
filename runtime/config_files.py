"""Reading scenario files (TOML): the file rules (runtime/files.py), ``base``
inheritance and the one-length rule of a run.

``base = "other.toml"`` (relative to the file) merges a parent scenario: tables
merge key by key, anything else is replaced. A chain has at most 8 parents and no file
twice (a cycle is named). Vehicle model paths are anchored to the file that names them.
"""
from __future__ import annotations

from pathlib import Path

from runtime.errors import ConfigError
from runtime.files import read_toml, resolved

WHAT = "scenario file"
MAX_BASES = 8


def merge(base: dict, child: dict) -> dict:
    out = dict(base)
    for k, v in child.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _anchor_model_paths(data: dict, folder: Path) -> None:
    """Vehicle model paths are relative to the file that names them."""
    for v in data.get("vehicles", []) if isinstance(data.get("vehicles"), list) else []:
        if isinstance(v, dict) and isinstance(v.get("model"), str):
            v["model"] = str(resolved(folder / v["model"]))


def read_with_base(path: Path, chain: tuple[Path, ...] = (), named: str = "") -> dict:
    """The scenario at ``path`` merged over its ``base`` chain; ``chain``: the files
    that named it, child first (a file met again is a cycle: ConfigError naming it),
    ``named``: how the last of them named it (its ``base``)."""
    path = resolved(path)
    if path in chain:
        names = " -> ".join(str(p) for p in (*chain, path))
        raise ConfigError(f"'base' cycle: {names}: a file may appear once in a base chain",
                          source=str(chain[-1]))
    try:
        data = read_toml(path, WHAT)
    except ConfigError as exc:
        if not chain:
            raise
        raise ConfigError(f"'base' = {named!r}: {exc}", source=str(chain[-1])) from None
    _anchor_model_paths(data, path.parent)
    parent = data.pop("base", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or len(chain) >= MAX_BASES:
        raise ConfigError(f"'base' = {parent!r}: must name a TOML file (at most "
                          f"{MAX_BASES} levels)", source=str(path))
    base = read_with_base(path.parent / parent, (*chain, path), parent)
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

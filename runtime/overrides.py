"""``--set dotted.key=value`` overrides of a scenario mapping, before validation.

The value is read as a TOML value (``1.5``, ``true``, ``[0.2, 0.1]``, ``"text"``);
a bare word that is not TOML is taken as a string (``coordination.mode=event``).
A numeric part indexes a list from 0: ``vehicles.1.lane_offset_m=12``.
"""
from __future__ import annotations

import copy
import tomllib

from runtime.errors import ConfigError
from runtime.files import loads_toml, shown


def parse_value(text: str):
    try:
        return loads_toml(f"v = {text}", f"--set value {shown(text)}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, overrides) -> dict:
    data = copy.deepcopy(data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. "
                              "--set coordination.epsilon2_m=0.5")
        node = data
        for depth, part in enumerate(parts[:-1]):
            node = _child(node, part, parts[: depth + 1], item)
        last = parts[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(f"--set {item!r}: '{key}' indexes a list of {len(node)}")
            node[int(last)] = parse_value(raw.strip())
        elif isinstance(node, dict):
            node[last] = parse_value(raw.strip())
        else:
            raise ConfigError(f"--set {item!r}: '{'.'.join(parts[:-1])}' is a value, not a table")
    return data


def _child(node, part: str, path: list[str], item: str):
    dotted = ".".join(path)
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise ConfigError(f"--set {item!r}: '{dotted}' needs an index 0..{len(node) - 1}")
        return node[int(part)]
    if not isinstance(node, dict):
        raise ConfigError(f"--set {item!r}: '{dotted}' is not a table")
    child = node.setdefault(part, {})
    if not isinstance(child, (dict, list)):
        raise ConfigError(f"--set {item!r}: '{dotted}' = {child!r} is a value, not a table")
    return child

"""Pydantic validation errors as the lines a scenario's author reads: the key, the value
and what is allowed (runtime/config.py, runtime/sweep_file.py)."""
from __future__ import annotations

from pydantic import BaseModel, ValidationError


def _dotted(loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _allowed_keys(model: type[BaseModel], loc) -> list[str]:
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        ann = getattr(field, "annotation", None)
        args = getattr(ann, "__args__", ()) or ()
        nxt = next((a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)), None)
        if nxt is None:
            return []
        model = nxt
    return sorted(model.model_fields)


def format_validation_error(exc: ValidationError, root: type[BaseModel]) -> list[str]:
    lines = []
    for err in exc.errors():
        loc, key = err["loc"], _dotted(err["loc"])
        if err["type"] == "extra_forbidden":
            allowed = ", ".join(_allowed_keys(root, loc))
            lines.append(f"unknown key '{key}' (allowed here: {allowed})")
        elif err["type"] == "missing":
            lines.append(f"missing key '{key}'")
        elif err["type"] == "value_error":
            lines.append(err["msg"].removeprefix("Value error, "))
        else:
            lines.append(f"'{key}' = {err['input']!r}: {err['msg']}")
    return lines

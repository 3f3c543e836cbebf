"""The scenario keys that set a flight-controller parameter's start value, as pydantic
fields built from the parameter declaration (sil/vehicle/firmware/parameters.py): a
key's type, range and default are its parameter's, declared there once. Validation at
load is the sections' own (strict, no NaN/inf): a bad value fails naming the key, the
value and what is allowed, and the firmware's table refuses the same values over
MAVLink."""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, create_model

from sil.vehicle.firmware.parameters import PARAMETERS, Parameter


def key_type(p: Parameter) -> Any:
    """The type of ``p``'s key: one of its choices (an enum), or a number in
    [low, high] (an int for INT32)."""
    if p.choices:
        return Literal[p.choices]
    return Annotated[int if p.kind == "INT32" else float, Field(ge=p.low, le=p.high)]


def key_default(p: Parameter) -> Any:
    """The key's default: the declared default (its choice for an enum); required when
    the parameter has none."""
    if p.default is None:
        return ...
    return p.choices[int(p.default)] if p.choices else p.default


def declared(key: str) -> Parameter:
    """The (first) parameter whose start value ``key`` ("section.field") sets."""
    return next(p for p in PARAMETERS if p.key == key)


# vehicles[].id: the vehicle's MAVLink system id (SYSID_THISMAV, MAV_SYSID)
VehicleId = key_type(declared("vehicles.id"))


def declared_keys(section: str):
    """Class decorator: the section ``cls`` with, after its own fields, one field per
    key of ``section`` that the parameters declare, in declaration order."""
    fields: dict[str, tuple[Any, Any]] = {}
    for p in PARAMETERS:
        sec, _, name = p.key.partition(".")
        if sec == section and name not in fields:
            fields[name] = (key_type(p), key_default(p))

    def build(cls):
        return create_model(cls.__name__, __base__=cls, __module__=cls.__module__,
                            __doc__=cls.__doc__, **fields)
    return build

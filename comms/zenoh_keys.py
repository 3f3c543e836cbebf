"""Zenoh key expressions of the gamma bus (docs/design.md section 7), under one fleet prefix:

- ``cpf/<fleet>/tx/<id>``: everything vehicle ``<id>`` sends (vehicle -> router);
- ``cpf/<fleet>/rx/<id>``: everything delivered to vehicle ``<id>`` (router -> vehicle);
- ``cpf/<fleet>/truth/<id>``: plant ``<id>``'s ground truth (plant -> router).

With the checks of the fleet name and the vehicle ids that go into them. Keys are
plain strings: this module does not import zenoh.
"""
from __future__ import annotations

import re

PREFIX = "cpf"
MAX_VEHICLE_ID = 0xFFFF  # the wire format's sender field is u16; 0 is the router

_FLEET_RE = re.compile(r"[A-Za-z0-9_.-]+")


def check_fleet(fleet: str) -> str:
    if not isinstance(fleet, str) or not _FLEET_RE.fullmatch(fleet):
        raise ValueError(f"fleet name {fleet!r}: expected one key chunk of letters, digits, "
                         f"'_', '.' or '-' (no '/', '*', '$', '?', '#' or spaces)")
    return fleet


def check_vehicle_id(vehicle_id: int) -> int:
    if isinstance(vehicle_id, bool) or not isinstance(vehicle_id, int) \
            or not 1 <= vehicle_id <= MAX_VEHICLE_ID:
        raise ValueError(f"vehicle id {vehicle_id!r}: expected an int in 1..{MAX_VEHICLE_ID} "
                         f"(0 is the router)")
    return vehicle_id


def tx_key(fleet: str, vehicle_id: int) -> str:
    """Key of everything vehicle ``vehicle_id`` sends: ``cpf/<fleet>/tx/<id>``."""
    return f"{PREFIX}/{check_fleet(fleet)}/tx/{check_vehicle_id(vehicle_id)}"


def truth_key(fleet: str, vehicle_id: int) -> str:
    """``cpf/<fleet>/truth/<id>``: plant -> router ground truth (never leaves the router)."""
    return f"{PREFIX}/{check_fleet(fleet)}/truth/{check_vehicle_id(vehicle_id)}"


def rx_key(fleet: str, vehicle_id: int) -> str:
    """Key of everything delivered to vehicle ``vehicle_id``: ``cpf/<fleet>/rx/<id>``."""
    return f"{PREFIX}/{check_fleet(fleet)}/rx/{check_vehicle_id(vehicle_id)}"

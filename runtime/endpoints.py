"""Addresses of a run's processes, derived from the scenario's ``[endpoints]``, and for one
vehicle from its ``[[vehicles]]`` entry's ``plant_host`` / ``autopilot_host`` where set."""
from __future__ import annotations

from runtime.config import Scenario


def router_endpoint(scn: Scenario) -> str:
    return f"tcp/{scn.endpoints.router_host}:{scn.endpoints.base_port}"


def _vehicle(scn: Scenario, vehicle_id: int):
    return next(v for v in scn.vehicles if v.id == vehicle_id)


def plant_host(scn: Scenario, vehicle_id: int) -> str:
    return _vehicle(scn, vehicle_id).plant_host or scn.endpoints.plant_host


def autopilot_host(scn: Scenario, vehicle_id: int) -> str:
    return _vehicle(scn, vehicle_id).autopilot_host or scn.endpoints.autopilot_host


def plant_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    return plant_host(scn, vehicle_id), scn.endpoints.base_port + 10 * vehicle_id


def autopilot_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    return autopilot_host(scn, vehicle_id), scn.endpoints.base_port + 10 * vehicle_id + 1


def router_clock_address(scn: Scenario) -> tuple[str, int]:
    """The router's UDP socket for lockstep clock marks (comms/lockstep_clock.py)."""
    return scn.endpoints.router_host, scn.endpoints.base_port + 1


def autopilot_clock_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    """Autopilot ``vehicle_id``'s UDP socket for lockstep clock marks."""
    return autopilot_host(scn, vehicle_id), scn.endpoints.base_port + 10 * vehicle_id + 2


def gcs_address(scn: Scenario) -> tuple[str, int] | None:
    if not scn.endpoints.gcs:
        return None
    host, port = scn.endpoints.gcs.removeprefix("udp:").rsplit(":", 1)
    return host, int(port)

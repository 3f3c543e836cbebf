"""Addresses of a run's processes, derived from the scenario's ``[endpoints]`` alone."""
from __future__ import annotations

from runtime.config import Scenario


def router_endpoint(scn: Scenario) -> str:
    return f"tcp/{scn.endpoints.router_host}:{scn.endpoints.base_port}"


def plant_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    return scn.endpoints.plant_host, scn.endpoints.base_port + 10 * vehicle_id


def autopilot_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    return scn.endpoints.autopilot_host, scn.endpoints.base_port + 10 * vehicle_id + 1


def router_clock_address(scn: Scenario) -> tuple[str, int]:
    """The router's UDP socket for lockstep clock marks (comms/lockstep_clock.py)."""
    return scn.endpoints.router_host, scn.endpoints.base_port + 1


def autopilot_clock_address(scn: Scenario, vehicle_id: int) -> tuple[str, int]:
    """Autopilot ``vehicle_id``'s UDP socket for lockstep clock marks."""
    return scn.endpoints.autopilot_host, scn.endpoints.base_port + 10 * vehicle_id + 2


def gcs_address(scn: Scenario) -> tuple[str, int] | None:
    if not scn.endpoints.gcs:
        return None
    host, port = scn.endpoints.gcs.removeprefix("udp:").rsplit(":", 1)
    return host, int(port)

"""Scenario sections [run] and [endpoints]: how long a run goes and at what rates, and
where its processes meet (docs/design.md section 8)."""
from __future__ import annotations

from typing import Annotated

from pydantic import Field, field_validator, model_validator

from runtime.config_base import Host, Section
from runtime.files import name_problem, shown


class RunCfg(Section):
    """How long a run goes (docs/design.md section 5, "The end of a run"): a fixed
    ``duration_s``, or, when it is omitted, until every vehicle's virtual target has
    reached the end of the centre path (gamma_i >= its length), at most
    ``max_duration_s`` (default: twice the path at path.speed_mps, see
    ``Scenario.max_duration_s``). Setting both is an error."""

    name: str = "run"
    duration_s: Annotated[float, Field(gt=0, le=1e6)] | None = None
    max_duration_s: Annotated[float, Field(gt=0, le=1e6)] | None = None
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 1
    control_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 10.0
    plant_rate_hz: Annotated[float, Field(gt=0, le=10000)] = 50.0
    # real time: a vehicle the router has not heard for this long is lost (its neighbours
    # are told and coordinate without it; the run ends when the others finish)
    vehicle_timeout_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    # real time: the router starts the mission time (tick 0 for every node) once every
    # vehicle has said HELLO after its bring-up, or this long after the first one did;
    # a vehicle up later joins the mission under way (docs/deployment.md "Mission time")
    fleet_start_timeout_s: Annotated[float, Field(gt=0, le=3600)] = 60.0
    # real time: SCHED_FIFO priority of the plants' and autopilots' loops (0: normal
    # scheduling), as autopilots on Linux run theirs; refused by the OS (no CAP_SYS_NICE,
    # RLIMIT_RTPRIO 0), a node says so and runs at normal priority
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 10

    @field_validator("name")
    @classmethod
    def _name(cls, name: str) -> str:
        """The name becomes a file name (runs/<name>-seed<N>): runtime/files.py's rule."""
        problem = name_problem(name)
        if problem:
            raise ValueError(f"run.name = {shown(name)}: {problem}; it names the run "
                             "directory runs/<name>-seed<N>")
        return name

    @model_validator(mode="after")
    def _rates(self):
        if self.duration_s is not None and self.max_duration_s is not None:
            raise ValueError(f"run.duration_s = {self.duration_s} and run.max_duration_s = "
                             f"{self.max_duration_s} are both set: give run.duration_s for a "
                             "fixed duration, or omit it to run until every target reaches the "
                             "end of the path, capped by run.max_duration_s")
        ratio = self.plant_rate_hz / self.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"run.plant_rate_hz = {self.plant_rate_hz}: must be a whole multiple "
                             f"of run.control_rate_hz = {self.control_rate_hz}")
        us = 1e6 / self.plant_rate_hz
        if abs(us - round(us)) > 1e-6:
            raise ValueError(f"run.plant_rate_hz = {self.plant_rate_hz}: must give a whole number "
                             "of microseconds per step")
        return self

class EndpointsCfg(Section):
    """Where the processes of a run meet. Ports derive from ``base_port`` so a run
    spread over processes (or hosts) needs nothing but this file:
    Zenoh router ``tcp/<router_host>:<base_port>``; plant i listens for MAVLink on
    UDP ``<plant_host>:<base_port + 10 i>``, autopilot i on ``<autopilot_host>:<base_port + 10 i + 1>``.
    Lockstep clock marks (UDP): router ``<router_host>:<base_port + 1>``, autopilot i
    ``<autopilot_host>:<base_port + 10 i + 2>``."""

    fleet: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")] = "fleet"  # key prefix cpf/<fleet>
    base_port: Annotated[int, Field(ge=1024, le=62000)] = 17000
    router_host: Host = "127.0.0.1"
    # every vehicle's, unless its [[vehicles]] entry says otherwise (plant_host, autopilot_host)
    plant_host: Host = "127.0.0.1"
    autopilot_host: Host = "127.0.0.1"
    # a ground station's MAVLink endpoint, "udp:HOST:PORT" (or "HOST:PORT"): every vehicle
    # sends its telemetry there and listens for the GCS's replies on the socket it sends from
    gcs: Annotated[str, Field(pattern=r"^$|^(udp:)?[A-Za-z0-9_.-]+:[0-9]{1,5}$")] = ""

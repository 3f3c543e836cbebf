"""Scenario sections [path], [[vehicles]] and [topology]: the centre path, the vehicles on
their lanes with their initial states, and the communication graph (docs/design.md
section 8)."""
from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from autopilot.core.path_shapes import shape, waypoint_corners
from autopilot.core.paths import CompositePath
from runtime.config_base import Edge, Host, Pair, Pos, Section
from runtime.config_params import VehicleId


class PathCfg(Section):
    """The centre path (autopilot/core/path_shapes.py). lawnmower: ``legs`` legs of
    ``leg_length_m`` joined by semicircles of ``turn_radius_m``; line: one leg; circle:
    ``laps`` laps of a circle of ``turn_radius_m``; waypoints: legs through
    ``waypoints_m`` (absolute NED [m]; origin/heading/legs do not apply) with corners
    rounded by arcs of ``turn_radius_m`` (the path passes near, not through, inner
    waypoints). lawnmower and circle start at ``origin_m`` heading ``heading_deg`` and
    turn first toward ``first_turn`` (+1: toward n, to starboard)."""

    type: Literal["lawnmower", "line", "waypoints", "circle"] = "lawnmower"
    leg_length_m: Pos = 150.0
    turn_radius_m: Pos = 30.0
    legs: Annotated[int, Field(ge=1, le=100)] = 3
    first_turn: Literal[1, -1] = 1
    origin_m: Pair = [0.0, 0.0]
    heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    speed_mps: Annotated[float, Field(gt=0, le=20)] = 1.25
    waypoints_m: Annotated[list[Pair], Field(max_length=10000)] | None = None
    laps: Annotated[float, Field(gt=0, le=100)] = 1.0

    @model_validator(mode="after")
    def _shape(self):
        if self.type != "waypoints":
            if self.waypoints_m is not None:
                raise ValueError(f"path.waypoints_m is set but path.type = {self.type!r}: "
                                 "waypoints are used only with path.type = 'waypoints'")
            return self
        if self.waypoints_m is None:
            raise ValueError("path.type = 'waypoints' needs path.waypoints_m = [[x, y], ...] "
                             "(NED [m], at least 2 waypoints)")
        try:
            waypoint_corners(self.waypoints_m, self.turn_radius_m)
        except ValueError as exc:
            raise ValueError(f"path.{exc}") from None
        return self

    def centre(self) -> CompositePath:
        """The centre path p_c(gamma) this table describes."""
        return shape(self.type, origin=tuple(self.origin_m), heading=math.radians(self.heading_deg),
                     leg_length=self.leg_length_m, turn_radius=self.turn_radius_m,
                     legs=self.legs, first_turn=self.first_turn, waypoints=self.waypoints_m,
                     laps=self.laps)


class InitialCfg(Section):
    x_m: float
    y_m: float
    heading_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0
    surge_mps: Annotated[float, Field(ge=-5, le=5)] = 0.0
    sway_mps: Annotated[float, Field(ge=-5, le=5)] = 0.0
    yaw_rate_dps: Annotated[float, Field(ge=-90, le=90)] = 0.0
    gamma_m: float = 0.0


class SurgeResponseCfg(Section):
    """One boat's identified speed response (tools/identify_surge.py prints this table),
    used where its observer runs on the surge model (observer.surge_input = "model", or a
    stock boat with ardupilot.water_speed = "model"); a key left out is observer.surge_*'s."""

    time_constant_s: Annotated[float, Field(ge=0.01, le=60)] | None = None
    gain: Annotated[float, Field(ge=0.5, le=2)] | None = None
    cap_mps: Annotated[float, Field(gt=0, le=20)] | None = None


class VehicleCfg(Section):
    # = MAVLink system id; 255 is the ground station's (sil/vehicle/links.py GCS_SYSTEM)
    id: VehicleId
    model: str                                # vehicle file, relative to the scenario
    lane_offset_m: Annotated[float, Field(ge=-1000, le=1000)] = 0.0
    initial: InitialCfg
    # what the autopilot drives (autopilot/profiles/ardupilot.py): "sil" = our plant (ODOMETRY in sim
    # time, lockstep-capable); "ardupilot" = a stock ArduPilot Rover boat (real time only;
    # in SIL the plant presents that face)
    profile: Literal["sil", "ardupilot"] = "sil"
    # this vehicle's addresses where they are not [endpoints]' (a deployment whose boats
    # differ: its flight controller at plant_host, its companion computer, which the
    # router's lockstep marks reach, at autopilot_host); "" = [endpoints]'
    plant_host: Host | Literal[""] = ""
    autopilot_host: Host | Literal[""] = ""
    # its surge response where it differs from observer.surge_*'s (SurgeResponseCfg)
    surge_response: SurgeResponseCfg | None = None


class TopologyCfg(Section):
    edges: Annotated[list[Edge], Field(min_length=1)]

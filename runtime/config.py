"""Scenario files (TOML): the schema assembled from its sections, validation and loading.

One file describes a run (docs/design.md section 8). Every key is typed with its unit in
its name and its allowed range; unknown keys, wrong types and out-of-range values
fail at load with a message naming the key, the value and what is allowed
(runtime/config_errors.py). ``base`` inheritance is read by runtime/config_files.py
(every file under the rules of runtime/files.py), ``--set`` overrides applied by
runtime/overrides.py.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

from pydantic import Field, ValidationError, model_validator

from autopilot.core.path_shapes import lane_fold
# the sections live in their own modules; Scenario (here) assembles them
from runtime.config_base import Section
from runtime.config_acoustic import check_acoustic
from runtime.config_channel import ChannelCfg
from runtime.config_control import CoordinationCfg, InnerLoopCfg, ObserverCfg, OuterLoopCfg
from runtime.config_errors import format_validation_error
from runtime.config_files import _one_length, read_with_base
from runtime.config_fleet import PathCfg, TopologyCfg, VehicleCfg
from runtime.config_run import EndpointsCfg, RunCfg
from runtime.config_vehicle import ArdupilotCfg, FirmwareCfg, MavlinkCfg, ZenohCfg
from runtime.config_world import EnvironmentCfg, FaultsCfg, NoiseCfg
from runtime.errors import ConfigError
from runtime.files import MAX_NESTING, nesting, nesting_rule, resolved
from runtime.vehicle import VehicleParams, load_vehicle


class Scenario(Section):
    run: RunCfg = RunCfg()
    path: PathCfg = PathCfg()
    # one MAVLink system id (1-254) per vehicle: up to 254 vehicles
    vehicles: Annotated[list[VehicleCfg], Field(min_length=2, max_length=254)]
    topology: TopologyCfg
    outer_loop: OuterLoopCfg = OuterLoopCfg()
    inner_loop: InnerLoopCfg = InnerLoopCfg()
    observer: ObserverCfg = ObserverCfg()
    coordination: CoordinationCfg = CoordinationCfg()
    environment: EnvironmentCfg = EnvironmentCfg()
    noise: NoiseCfg = NoiseCfg()
    faults: FaultsCfg = FaultsCfg()
    endpoints: EndpointsCfg = EndpointsCfg()
    mavlink: MavlinkCfg = MavlinkCfg()
    firmware: FirmwareCfg = FirmwareCfg()
    ardupilot: ArdupilotCfg = ArdupilotCfg()
    zenoh: ZenohCfg = ZenohCfg()
    channel: ChannelCfg = ChannelCfg()

    @model_validator(mode="after")
    def _fleet(self):
        ids = [v.id for v in self.vehicles]
        if len(set(ids)) != len(ids):
            raise ValueError(f"vehicles: ids {ids} are not unique")
        for i, j in self.topology.edges:
            if i not in ids or j not in ids or i == j:
                raise ValueError(f"topology.edges: edge [{i}, {j}] must join two "
                                 f"different vehicle ids of {sorted(ids)}")
        seen = set()
        for i, j in self.topology.edges:
            if frozenset((i, j)) in seen:
                raise ValueError(f"topology.edges: edge [{i}, {j}] is listed twice (edges are "
                                 "undirected: [i, j] and [j, i] are the same edge)")
            seen.add(frozenset((i, j)))
        centre = self.path.centre()
        for k, v in enumerate(self.vehicles):
            fold = lane_fold(centre, v.lane_offset_m)
            if fold is not None:
                gamma, arc = fold
                side = "starboard (n)" if arc.kappa > 0 else "port (-n)"
                raise ValueError(
                    f"vehicles[{k}].lane_offset_m = {v.lane_offset_m} (vehicle id {v.id}): the "
                    f"lane is on the inside of the {side} turn of radius {arc.radius:g} m "
                    f"(path.turn_radius_m = {self.path.turn_radius_m}) starting at gamma = "
                    f"{gamma:.1f} m; a lane offset on the inside of a turn must be smaller than "
                    "its radius in magnitude (the lane would fold back on itself)")
        lonely = [v for v in ids if not any(v in e for e in self.topology.edges)]
        if lonely:
            raise ValueError(f"topology.edges: vehicles {lonely} have no neighbour")
        if not _connected(ids, self.topology.edges):
            raise ValueError(f"topology.edges = {self.topology.edges}: the graph must be "
                             "connected, or the fleet cannot coordinate (L_2 = 0)")
        check_acoustic(self.channel, ids)
        nb = self.neighbours_of()
        for link in self.channel.links:
            if link.dst not in nb.get(link.src, ()):
                raise ValueError(f"channel.links: [{link.src} -> {link.dst}] is not an edge "
                                 f"of topology.edges")
        c = self.coordination
        if c.delay_protocol != "none" and (c.mode != "event" or c.estimator == "fleet"):
            raise ValueError(f"coordination.delay_protocol = {c.delay_protocol!r} needs "
                             "mode = 'event' and a per-link estimator (anchor, per_link, "
                             f"degree or nominal), not mode = {c.mode!r} with estimator = "
                             f"{c.estimator!r} (Sec. 4.3: one estimation block per link)")
        strangers = sorted({f.vehicle for f in self.faults.measurements} - set(ids))
        if strangers:
            raise ValueError(f"faults.measurements: vehicles {strangers} are not in the scenario "
                             f"(vehicles: {sorted(ids)})")
        if any(v.profile == "ardupilot" for v in self.vehicles) and \
                self.mavlink.vehicle_type != "surface_boat":
            raise ValueError("vehicles with profile = 'ardupilot' are ArduPilot Rover boats: "
                             "set mavlink.vehicle_type = 'surface_boat'")
        if self.zenoh.auth == "files" and not self.zenoh.credentials_dir:
            raise ValueError("zenoh.auth = 'files' needs zenoh.credentials_dir (a directory "
                             "with users.txt and one <user>.cred per process)")
        taken = sorted(set(self.mavlink.gcs_system_ids) & set(ids))
        if taken and "gcs_system_ids" in self.mavlink.model_fields_set:
            raise ValueError(f"mavlink.gcs_system_ids = {self.mavlink.gcs_system_ids}: {taken} "
                             "are vehicle ids (vehicles[].id); a ground station needs an id of "
                             "its own")
        sg = self.mavlink.signing
        if sg.enabled and not sg.generate and not sg.companion_key_file:
            raise ValueError("mavlink.signing.enabled = true needs mavlink.signing.companion_key_file "
                             "(a key file, never the key itself) or mavlink.signing.generate = true")
        hb = self.mavlink.heartbeat_hz * self.firmware.heartbeat_timeout_s
        if hb < 2.0:
            raise ValueError(f"firmware.heartbeat_timeout_s = {self.firmware.heartbeat_timeout_s} "
                             f"with mavlink.heartbeat_hz = {self.mavlink.heartbeat_hz}: the timeout "
                             "must span at least 2 heartbeats")
        top = self.endpoints.base_port + 10 * max(ids) + 2
        if top > 65535:
            raise ValueError(f"endpoints.base_port = {self.endpoints.base_port}: vehicle "
                             f"{max(ids)} would need port {top} > 65535")
        ratio = self.run.control_rate_hz / self.coordination.periodic_rate_hz
        if self.coordination.mode == "periodic" and abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"coordination.periodic_rate_hz ({self.coordination.periodic_rate_hz})"
                             f" must divide run.control_rate_hz ({self.run.control_rate_hz})")
        return self

    def gcs_systems(self) -> frozenset[int]:
        """The system ids a vehicle serves as ground stations: ``mavlink.gcs_system_ids``
        without the fleet's own ids (the default list may hold some; a written one not)."""
        return frozenset(self.mavlink.gcs_system_ids) - {v.id for v in self.vehicles}

    # ---- how long the run goes (docs/design.md section 5) -----------------------------

    @property
    def until_path_end(self) -> bool:
        """True: the run ends when every target reaches the path's end (or at the cap)."""
        return self.run.duration_s is None

    def path_length_m(self) -> float:
        """Length of the centre path [m]: a target has arrived once gamma_i >= it."""
        return self.path.centre().length

    def max_duration_s(self) -> float:
        """The cap of a run until the path end [s]: run.max_duration_s, or by default
        twice the centre path at path.speed_mps, rounded up to a whole control tick,
        at most 1e6 s."""
        if self.run.max_duration_s is not None:
            return self.run.max_duration_s
        hz = self.run.control_rate_hz
        ticks = math.ceil(2.0 * self.path_length_m() / self.path.speed_mps * hz - 1e-9)
        return min(1e6, ticks / hz)

    def run_ticks(self) -> int:
        """Planned control ticks: the fixed duration's, or the cap's (a run until the path
        end may stop earlier; its actual end is in metrics.json ``end``)."""
        seconds = self.run.duration_s if self.run.duration_s is not None else self.max_duration_s()
        return round(seconds * self.run.control_rate_hz)

    def max_gamma_rate_mps(self) -> float:
        """A bound on |d gamma / dt| no genuine vehicle exceeds (gamma messages beyond it
        are dropped): Strategy II's targets reach ~3.1 x the path speed at the start."""
        return 4.0 * self.path.speed_mps + 5.0

    def check_mode(self, mode: str) -> None:
        """ConfigError if a vehicle's profile cannot run in ``mode``."""
        stock = [v.id for v in self.vehicles if v.profile == "ardupilot"]
        if stock and mode != "realtime":
            raise ConfigError(f"vehicles {stock} have profile = 'ardupilot' (a stock flight "
                              f"controller on its own clock): --mode {mode} is not possible, "
                              "use --mode realtime")

    def neighbours_of(self) -> dict[int, tuple[int, ...]]:
        nb: dict[int, set[int]] = {v.id: set() for v in self.vehicles}
        for i, j in self.topology.edges:
            nb[i].add(j)
            nb[j].add(i)
        return {k: tuple(sorted(v)) for k, v in nb.items()}


def _connected(ids, edges) -> bool:
    seen, todo = {ids[0]}, [ids[0]]
    while todo:
        a = todo.pop()
        for i, j in edges:
            for b in ((j,) if i == a else (i,) if j == a else ()):
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
    return len(seen) == len(ids)


class LoadedScenario:
    """A validated scenario, its vehicle models and where it came from."""

    def __init__(self, scenario: Scenario, source: Path, models: dict[int, VehicleParams],
                 model_paths: dict[int, Path]):
        self.scenario, self.source = scenario, source
        self.models, self.model_paths = models, model_paths

    def resolved_dict(self) -> dict:
        """Everything, defaults filled in and model paths absolute: re-runs the same run."""
        data = _drop_none(self.scenario.model_dump(mode="json"))
        for v in data["vehicles"]:
            v["model"] = str(self.model_paths[v["id"]])
        if data["zenoh"]["credentials_dir"]:
            data["zenoh"]["credentials_dir"] = str(
                resolved(self.source.parent / data["zenoh"]["credentials_dir"]))
        signing = data["mavlink"]["signing"]
        for key in ("companion_key_file", "gcs_key_file"):   # relative to the source file
            if signing[key]:
                signing[key] = str(resolved(self.source.parent / signing[key]))
        return data


def _drop_none(value):
    """TOML has no null: an unset optional key is simply absent."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def load_scenario(path: str | Path, overrides: list[str] = ()) -> LoadedScenario:
    """Read, merge, override and validate a scenario; load its vehicle files."""
    from runtime.overrides import apply_overrides  # keeps this module about the schema

    path = resolved(path)
    data = apply_overrides(read_with_base(path), overrides)
    if nesting(data) > MAX_NESTING:      # dotted --set keys nest too
        raise ConfigError(f"--set: {nesting_rule()}", source=str(path))
    _one_length(data, overrides)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, Scenario), source=str(path)) from None
    models, model_paths = {}, {}
    for k, v in enumerate(scenario.vehicles):
        model_path = resolved(path.parent / v.model)
        try:
            models[v.id] = load_vehicle(model_path)
        except ConfigError as exc:
            raise ConfigError(f"vehicles[{k}].model = {v.model!r}: {exc}", source=str(path)) from None
        model_paths[v.id] = model_path
    return LoadedScenario(scenario, path, models, model_paths)

"""Scenario files (TOML): schema, validation, ``base`` inheritance and ``--set`` overrides.

One file describes a run (docs/design.md section 8). Every key is typed with its unit in
its name and its allowed range; unknown keys, wrong types and out-of-range values
fail at load with a message naming the key, the value and what is allowed.
``base = "other.toml"`` (relative to the file) merges a parent scenario: tables
merge key by key, anything else is replaced.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, Field, ValidationError, model_validator

from autopilot.core.path_shapes import lane_fold, shape, waypoint_corners
from autopilot.core.paths import CompositePath
# the sections live in three modules; Scenario (here) assembles them
from runtime.config_base import Edge, NonNeg, Pair, Pos, PosPair, Section
from runtime.config_channel import ChannelCfg
from runtime.config_params import VehicleId, declared_keys
from runtime.config_vehicle import ArdupilotCfg, FirmwareCfg, MavlinkCfg, ZenohCfg
from runtime.errors import ConfigError
from runtime.vehicle import VehicleParams, load_vehicle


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
    # real time: SCHED_FIFO priority of the plants' and autopilots' loops (0: normal
    # scheduling), as autopilots on Linux run theirs; refused by the OS (no CAP_SYS_NICE,
    # RLIMIT_RTPRIO 0), a node says so and runs at normal priority
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 10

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


class VehicleCfg(Section):
    # = MAVLink system id; 255 is the ground station's (sil/vehicle/links.py GCS_SYSTEM)
    id: VehicleId
    model: str                                # vehicle file, relative to the scenario
    lane_offset_m: Annotated[float, Field(ge=-1000, le=1000)] = 0.0
    initial: InitialCfg
    # what the autopilot drives (autopilot/ardupilot.py): "sil" = our plant (ODOMETRY in sim
    # time, lockstep-capable); "ardupilot" = a stock ArduPilot Rover boat (real time only;
    # in SIL the plant presents that face)
    profile: Literal["sil", "ardupilot"] = "sil"


class TopologyCfg(Section):
    edges: Annotated[list[Edge], Field(min_length=1)]


class OuterLoopCfg(Section):
    strategy: Literal[1, 2] = 2
    delta_m: Annotated[float, Field(lt=0, ge=-100)] = -3.0
    k_x_mps: Pos = 0.3
    k_y_mps: Pos = 0.3
    k_z_per_s: Pos = 5.0


@declared_keys("inner_loop")
class InnerLoopCfg(Section):
    """Start values of INL_K_U, INL_K_R, INL_DFILT_S (sil/vehicle/firmware/parameters.py)."""


class ObserverCfg(Section):
    # "eq6": the paper's observer (6), gains below; "kalman": a Kalman filter on the same
    # inputs (autopilot/core/kalman_observer.py), R from noise.position_m, Q from
    # noise.surge_mps, noise.heading_deg at path.speed_mps and the kalman_* keys
    kind: Literal["eq6", "kalman"] = "eq6"
    k_p_per_s: PosPair = [1.0, 1.0]
    k_c_per_s2: PosPair = [0.2, 0.2]
    # 1 sigma of the water-relative velocity model's own error (sway estimate, inputs
    # held over a period), added in quadrature to the surge and heading noise [m/s]
    kalman_model_velocity_mps: Annotated[NonNeg, Field(le=10)] = 0.02
    # the current's random walk: how fast the estimate may move [m/s per sqrt(s)]
    kalman_current_walk_mps_per_sqrt_s: Annotated[Pos, Field(le=10)] = 0.002
    # prior 1 sigma of the current, started at zero [m/s]
    kalman_current0_mps: Annotated[Pos, Field(le=10)] = 0.5
    # the position the outer loop's error e uses: the measured one (the paper's laws)
    # or the observer's estimate (eq6: p_hat of (6a); kalman: the filtered position)
    control_position: Literal["measured", "estimate"] = "measured"


class CoordinationCfg(Section):
    mode: Literal["continuous", "event", "periodic"] = "event"
    k_xi_per_s: Pos = 0.05
    epsilon2_m: Pos = 1.0
    # neighbour estimation blocks (autopilot/core/coordinator.py, docs/coordination-
    # estimators.md): one per link (the first four; the delay protocols need one of
    # them) or ``fleet``, eq. (14) over the whole fleet (every broadcast heard by all)
    estimator: Literal["anchor", "per_link", "degree", "nominal", "fleet"] = "anchor"
    periodic_rate_hz: Pos = 10.0
    # Sec. 4.3: none = update on receipt; handshake = "received" reply, both ends
    # update at t_k + 2 tau; tau_max = both update at t_k + tau_max if the reply came.
    delay_protocol: Literal["none", "handshake", "tau_max"] = "none"
    tau_max_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    handshake_timeout_s: Annotated[float, Field(gt=0, le=600)] = 10.0  # no reply: send again
    # guard time added to the replier's update time, so a reply up to this much slower
    # than its message still lets both ends update at the same instant
    handshake_margin_s: Annotated[float, Field(ge=0, le=600)] = 0.0


class EnvironmentCfg(Section):
    current_mps: Pair = [0.2, 0.1]  # inertial (North, East), unknown to the autopilot


class NoiseCfg(Section):
    position_m: NonNeg = 0.3
    heading_deg: NonNeg = 0.5
    surge_mps: NonNeg = 0.02
    yaw_rate_dps: NonNeg = 0.2


class EndpointsCfg(Section):
    """Where the processes of a run meet. Ports derive from ``base_port`` so a run
    spread over processes (or hosts) needs nothing but this file:
    Zenoh router ``tcp/<router_host>:<base_port>``; plant i listens for MAVLink on
    UDP ``<plant_host>:<base_port + 10 i>``, autopilot i on ``<autopilot_host>:<base_port + 10 i + 1>``.
    Lockstep clock marks (UDP): router ``<router_host>:<base_port + 1>``, autopilot i
    ``<autopilot_host>:<base_port + 10 i + 2>``."""

    fleet: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")] = "fleet"  # key prefix cpf/<fleet>
    base_port: Annotated[int, Field(ge=1024, le=62000)] = 17000
    router_host: str = "127.0.0.1"
    plant_host: str = "127.0.0.1"
    autopilot_host: str = "127.0.0.1"
    # a ground station's MAVLink endpoint, "udp:HOST:PORT" (or "HOST:PORT"): every vehicle
    # sends its telemetry there and listens for the GCS's replies on the socket it sends from
    gcs: Annotated[str, Field(pattern=r"^$|^(udp:)?[A-Za-z0-9_.-]+:[0-9]{1,5}$")] = ""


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
        if any(v.profile == "ardupilot" for v in self.vehicles) and \
                self.mavlink.vehicle_type != "surface_boat":
            raise ValueError("vehicles with profile = 'ardupilot' are ArduPilot Rover boats: "
                             "set mavlink.vehicle_type = 'surface_boat'")
        if self.zenoh.auth == "files" and not self.zenoh.credentials_dir:
            raise ValueError("zenoh.auth = 'files' needs zenoh.credentials_dir (a directory "
                             "with users.txt and one <user>.cred per process)")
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
                (self.source.parent / data["zenoh"]["credentials_dir"]).resolve())
        signing = data["mavlink"]["signing"]
        for key in ("companion_key_file", "gcs_key_file"):   # relative to the source file
            if signing[key]:
                signing[key] = str((self.source.parent / signing[key]).resolve())
        return data


def _drop_none(value):
    """TOML has no null: an unset optional key is simply absent."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def read_toml(path: Path) -> dict:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"scenario file not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"scenario path is a directory, not a TOML file: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a text file (TOML expected)") from None


def merge(base: dict, child: dict) -> dict:
    out = dict(base)
    for k, v in child.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _anchor_model_paths(data: dict, folder: Path) -> None:
    """Vehicle model paths are relative to the file that names them."""
    for v in data.get("vehicles", []) if isinstance(data.get("vehicles"), list) else []:
        if isinstance(v, dict) and isinstance(v.get("model"), str):
            v["model"] = str((folder / v["model"]).resolve())


def read_with_base(path: Path, depth: int = 0) -> dict:
    data = read_toml(path)
    _anchor_model_paths(data, path.parent)
    parent = data.pop("base", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or depth > 8:
        raise ConfigError(f"'base' = {parent!r}: must name a TOML file (at most 8 levels)",
                          source=str(path))
    base = read_with_base((path.parent / parent).resolve(), depth + 1)
    _one_length(base, [f"run.{k}=" for k in _RUN_LENGTH if k in (data.get("run") or {})]
                if isinstance(data.get("run"), dict) else [])
    return merge(base, data)


def load_scenario(path: str | Path, overrides: list[str] = ()) -> LoadedScenario:
    """Read, merge, override and validate a scenario; load its vehicle files."""
    from runtime.overrides import apply_overrides  # keeps this module about the schema

    path = Path(path).resolve()
    data = apply_overrides(read_with_base(path), overrides)
    _one_length(data, overrides)
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, Scenario), source=str(path)) from None
    models, model_paths = {}, {}
    for k, v in enumerate(scenario.vehicles):
        model_path = (path.parent / v.model).resolve()
        try:
            models[v.id] = load_vehicle(model_path)
        except ConfigError as exc:
            raise ConfigError(f"vehicles[{k}].model = {v.model!r}: {exc}", source=str(path)) from None
        model_paths[v.id] = model_path
    return LoadedScenario(scenario, path, models, model_paths)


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

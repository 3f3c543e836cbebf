"""Scenario sections of the vehicles' MAVLink side: signing, the SIL flight controller
([firmware]), Zenoh authentication ([zenoh]) and the ArduPilot profile ([ardupilot]).
The keys that start a flight-controller parameter come from its declaration
(sil/vehicle/firmware/parameters.py, via runtime/config_params.py)."""
from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator

from runtime.config_base import Section
from runtime.config_params import declared_keys


# ground-station system ids served by default: 255 (MAVProxy, QGroundControl, Mission
# Planner), 245 (MAVSDK's own id as a ground station), 250-254 (other GCSs)
GCS_SYSTEM_IDS = (255, 245, 250, 251, 252, 253, 254)
VEHICLE = "{vehicle}"   # in a key file's path: the vehicle id of the process reading it
_BRACED = re.compile(r"\{[^{}]*\}?|\}")


class SigningCfg(Section):
    """MAVLink 2 signing per link. Key files hold 64 hex digits or a passphrase (key =
    sha256 of it, as MAVProxy derives it); never put a key in the scenario itself.
    A key file's path may hold ``{vehicle}``, replaced by the id of the vehicle whose
    process reads it (one key per vehicle, written once for the fleet:
    ``"keys/vehicle-{vehicle}-companion.key"``); no other ``{...}`` is allowed.
    ``generate = true`` makes throwaway keys in the run directory (SIL runs only)."""

    enabled: bool = False
    companion_key_file: str = ""   # autopilot <-> vehicle; relative to the scenario file
    gcs_key_file: str = ""         # vehicle <-> ground station ("" = GCS link unsigned)
    generate: bool = False

    @field_validator("companion_key_file", "gcs_key_file")
    @classmethod
    def _placeholders(cls, value: str, info: ValidationInfo) -> str:
        bad = _BRACED.search(value.replace(VEHICLE, ""))
        if bad:
            raise ValueError(f"mavlink.signing.{info.field_name} = {value!r}: {bad.group()!r} is "
                             f"not allowed; the only placeholder is {VEHICLE} (replaced by the "
                             "vehicle id, e.g. 'keys/vehicle-{vehicle}-companion.key')")
        return value

    def key_file(self, field: str, vehicle: int | None) -> str:
        """``field``'s path ("companion_key_file" or "gcs_key_file") for ``vehicle``:
        ``{vehicle}`` replaced by its id. ValueError if the path has ``{vehicle}`` and
        no vehicle is given."""
        name = getattr(self, field)
        if VEHICLE not in name:
            return name
        if vehicle is None:
            raise ValueError(f"mavlink.signing.{field} = {name!r} names one key per vehicle "
                             "({vehicle}), but no vehicle id was given")
        return name.replace(VEHICLE, str(vehicle))


class MavlinkCfg(Section):
    vehicle_type: Literal["submarine", "surface_boat"] = "submarine"  # HEARTBEAT MAV_TYPE
    heartbeat_hz: Annotated[float, Field(ge=0.5, le=10)] = 1.0
    telemetry_hz: Annotated[float, Field(gt=0, le=50)] = 2.0  # GLOBAL_POSITION_INT, ATTITUDE, NAMED_VALUE_FLOAT
    signing: SigningCfg = SigningCfg()
    origin_lat_deg: Annotated[float, Field(ge=-89, le=89)] = 38.6936   # local NED origin
    origin_lon_deg: Annotated[float, Field(ge=-180, le=180)] = -9.2080
    origin_alt_m: float = 0.0
    tlog_epoch_s: Annotated[int, Field(ge=0)] = 1_767_225_600  # tlog time = this + sim time (2026-01-01)
    # system ids served as a ground station on the GCS link (endpoints.gcs): MAVProxy,
    # QGroundControl, Mission Planner (255), MAVSDK's default (245), others of 250-254. A
    # vehicle's own id is never a GCS: the default leaves the fleet's ids out, a list
    # written in the scenario must not hold one (runtime/config.py)
    gcs_system_ids: list[int] = Field(default_factory=lambda: list(GCS_SYSTEM_IDS))

    @field_validator("gcs_system_ids", mode="before")
    @classmethod
    def _gcs_ids(cls, value):
        if not isinstance(value, list) or not 1 <= len(value) <= 16:
            raise ValueError(f"mavlink.gcs_system_ids = {value!r}: a list of 1 to 16 MAVLink "
                             "system ids (1-255), e.g. [255, 245]")
        bad = [v for v in value if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255]
        if bad:
            raise ValueError(f"mavlink.gcs_system_ids = {value!r}: {bad[0]!r} is not a MAVLink "
                             "system id (a whole number 1-255)")
        if len(set(value)) != len(value):
            raise ValueError(f"mavlink.gcs_system_ids = {value!r}: an id is listed twice")
        return value


@declared_keys("firmware")
class FirmwareCfg(Section):
    """The SIL vehicle's flight controller (sil/vehicle/flight_controller.py): the start values of
    its parameters FS_SP_TIMEOUT, FS_HB_TIMEOUT, FS_ACTION, SP_U_MAX, SP_R_MAX,
    SP_MAX_AHEAD, SP_MAX_AGE and the position hold's PH_* (the poshold_* keys). Keys,
    ranges and defaults are those of the parameter declaration
    (sil/vehicle/firmware/parameters.py), which also gives the ground-station
    telemetry rates (TEL_*_HZ)."""


class ZenohCfg(Section):
    """Authentication of every Zenoh session (comms/zenoh_auth.py). "generate": throwaway
    credentials in ``<run_dir>/keys/zenoh`` for a SIL run (made by the harness, or by the
    first node started by hand with that run directory); "files": ``credentials_dir``
    (relative to the scenario) holds ``users.txt`` and one ``<user>.cred`` per process,
    for a deployment; "off": no authentication (anyone on the network may join)."""

    auth: Literal["generate", "files", "off"] = "generate"
    credentials_dir: str = ""


@declared_keys("ardupilot")   # face_wp_speed_mps: WP_SPEED (sil/vehicle/firmware/parameters.py)
class ArdupilotCfg(Section):
    """Driving ArduPilot Rover boats (profile "ardupilot"). The autopilot side: how old the
    vehicle's state may be before it stops commanding, the rate it asks its streams at,
    where the surge through the water comes from, how long the start may take. The
    SIL plant's ArduPilot face: when it lets itself be armed and put in GUIDED (seconds
    after boot), and its WP_SPEED."""

    state_max_age_s: Annotated[float, Field(gt=0, le=10)] = 0.5
    stream_rate_hz: Annotated[float, Field(ge=1, le=50)] = 10.0
    # where the observer's surge through the water comes from (docs/observers.md,
    # "Without a water-speed sensor"): "model": predicted from the autopilot's own speed
    # command by the boat's identified response (observer.surge_* and
    # vehicles[].surge_response; the current is then observable on straight legs);
    # "estimate": heading projection of (ground velocity - current estimate), whose
    # along-heading current is observed only through turns (biased: kept as the
    # contrast); "measured": VFR_HUD.airspeed (a boat with a water-speed sensor)
    water_speed: Literal["model", "estimate", "measured"] = "model"
    bring_up_timeout_s: Annotated[float, Field(gt=0, le=600)] = 120.0
    face_arm_after_s: Annotated[float, Field(ge=0, le=600)] = 25.0
    face_guided_after_s: Annotated[float, Field(ge=0, le=600)] = 45.0
    # the face's speed loop in GUIDED (sil/vehicle/faces/ardupilot.py): "water" holds the
    # surge through the water (our plant's inner loop); "ground" holds the speed over
    # ground along the heading, as Rover's loop does (docs/stock-boats.md)
    face_speed_loop: Literal["water", "ground"] = "water"
    # the mode each boat is put in at the end of a run (path end or duration), the operator
    # told: HOLD (stops and stays armed), LOITER, RTL or SMART_RTL (where the firmware has
    # them: refused, HOLD), or "GUIDED": left as it is (Rover stops 3 s after the last target)
    end_mode: Literal["HOLD", "LOITER", "RTL", "SMART_RTL", "GUIDED"] = "HOLD"

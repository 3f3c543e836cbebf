"""The SIL flight controller's parameters, each declared once, beside the firmware (as
PX4 declares a module's parameters next to the module, in its module.yaml): name,
MAVLink type, default, range, unit, text, and what sets its start value.

A declaration is data: this module imports nothing of the project (stdlib only), so
the ground floor (runtime/) may read it as well as the firmware. The scenario schema
and the firmware both read it:

- the schema (runtime/config_params.py) makes each ``key`` a field of its section,
  with the parameter's range and default; the vehicle file's ``model_key`` values are
  checked against the declared range when the file is loaded (runtime/vehicle.py).
  A bad value fails at load, naming the key, the value and what is allowed;
- the flight controller (sil/vehicle/flight_controller.py) builds the parameter table
  a ground station reads and sets over MAVLink (sil/vehicle/firmware/params.py) from
  the same declarations, starting each at the value its key gave: a PARAM_SET
  outside the range is refused.

So a range lives here and nowhere else. Names are at most 16 characters of [A-Z0-9_],
ranges are inclusive, the order is the table's index order (a GCS sees it).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Parameter:
    name: str                 # MAVLink param_id: <= 16 chars of [A-Z0-9_]
    kind: str                 # MAVLink type: "REAL32" or "INT32" (whole values)
    default: float | None     # start value unless ``key`` sets it; None: ``key`` or
                              # ``model_key`` always gives it
    low: float                # inclusive range, for the table and for the key
    high: float
    unit: str
    text: str                 # ASCII: what a ground station shows
    key: str = ""             # scenario key "section.field" that sets the start value
                              # ("vehicles.id": the vehicle's own entry)
    model_key: str = ""       # or the vehicle file's key (configs/vehicles/*.toml)
    choices: tuple[str, ...] = ()   # an INT32 enum: the key's value for 0, 1, ...
    faces: tuple[str, ...] = ("sil", "ardupilot")   # vehicle profiles whose table has it
    fixed: bool = False       # read-only: the table's range is the start value


# ground-station streams: parameter, MAVLink message, default rate [Hz]
_RATES = (("TEL_HB_HZ", "HEARTBEAT", 1.0), ("TEL_SYS_HZ", "SYS_STATUS", 1.0),
          ("TEL_GPS_HZ", "GPS_RAW_INT", 2.0), ("TEL_GPOS_HZ", "GLOBAL_POSITION_INT", 2.0),
          ("TEL_LPOS_HZ", "LOCAL_POSITION_NED", 2.0), ("TEL_ATT_HZ", "ATTITUDE", 4.0),
          ("TEL_VFR_HZ", "VFR_HUD", 2.0), ("TEL_HOME_HZ", "HOME_POSITION", 0.2))
TELEMETRY_PARAMS = {name: msg for name, msg, _ in _RATES}   # parameter -> MAVLink message

# position hold (sil/vehicle/firmware/station_keeping.py), where the stock firmware's
# hold mode holds position (the submarine: ArduSub's POSHOLD): name, default, range,
# unit, text, scenario key firmware.poshold_<field>. With the defaults the Sirene-like
# hull, entering at 1.25 m/s against a 0.22 m/s current, is within 0.3 m of the hold
# point 30 s later (docs/ground-stations.md)
_HOLD = (("PH_SPEED_MAX", 0.5, 0.05, 5.0, "m/s", "approach speed over ground", "speed_max_mps"),
         ("PH_RADIUS", 3.0, 0.1, 100.0, "m", "approach slows linearly inside this",
          "radius_m"),
         ("PH_HDG_GAIN", 0.8, 0.01, 10.0, "1/s", "yaw-rate ref per rad of heading error",
          "heading_gain_per_s"),
         ("PH_YAW_RATE_MAX", 0.3, 0.01, 10.0, "rad/s", "yaw-rate reference limit",
          "yaw_rate_max_rps"),
         ("PH_CUR_TAU", 5.0, 0.5, 600.0, "s", "time constant of the current estimate",
          "current_tau_s"))

_SYSID_TEXT = "MAVLink system id (= vehicle id; fixed by the scenario)"
_REAL, _INT = "REAL32", "INT32"

PARAMETERS: tuple[Parameter, ...] = (
    # 255 is the ground station's system id (sil/vehicle/links.py GCS_SYSTEM)
    Parameter("SYSID_THISMAV", _INT, None, 1, 254, "", _SYSID_TEXT, key="vehicles.id",
              faces=("sil",), fixed=True),
    Parameter("MAV_SYSID", _INT, None, 1, 254, "", _SYSID_TEXT, key="vehicles.id",
              faces=("ardupilot",), fixed=True),                 # ArduPilot Rover's name
    Parameter("INL_K_U", _REAL, 1500.0, 1.0, 1e6, "N s/m", "inner loop surge-speed gain k_u",
              key="inner_loop.k_u_N_s_per_m"),
    Parameter("INL_K_R", _REAL, 3000.0, 1.0, 1e6, "N m s", "inner loop yaw-rate gain k_r",
              key="inner_loop.k_r_N_m_s"),
    Parameter("INL_DFILT_S", _REAL, 2.0, 0.05, 60.0, "s",
              "time constant of the setpoint-derivative filter",
              key="inner_loop.derivative_filter_s"),
    Parameter("MOT_TAU_U_MAX", _REAL, None, 1.0, 1e7, "N", "surge thrust limit",
              model_key="tau_u_max_N"),
    Parameter("MOT_TAU_R_MAX", _REAL, None, 1.0, 1e7, "N m", "yaw torque limit",
              model_key="tau_r_max_N_m"),
    # 1 s without a setpoint is 10 missed control periods (PX4's COM_OF_LOSS_T is 1 s,
    # ArduPilot Rover stops after 3 s); 3 s without a companion HEARTBEAT is 3 missed
    Parameter("FS_SP_TIMEOUT", _REAL, 1.0, 0.2, 60.0, "s",
              "GUIDED: no valid setpoint for this long -> failsafe",
              key="firmware.setpoint_timeout_s"),
    Parameter("FS_HB_TIMEOUT", _REAL, 3.0, 1.0, 60.0, "s",
              "GUIDED: no companion HEARTBEAT for this long -> failsafe",
              key="firmware.heartbeat_timeout_s"),
    Parameter("FS_ACTION", _INT, 0, 0, 1, "", "failsafe action: 0 HOLD, 1 HOLD and disarm",
              key="firmware.failsafe_action", choices=("hold", "disarm")),
    # setpoints beyond these are dropped; the paper scenarios need at most 2.35 m/s, 0.55 rad/s
    Parameter("SP_U_MAX", _REAL, 5.0, 0.1, 20.0, "m/s",
              "setpoints with |surge| above this are dropped",
              key="firmware.setpoint_max_surge_mps"),
    Parameter("SP_R_MAX", _REAL, 2.0, 0.01, 10.0, "rad/s",
              "setpoints with |yaw rate| above this are dropped",
              key="firmware.setpoint_max_yaw_rate_rps"),
    Parameter("SP_MAX_AHEAD", _REAL, 0.5, 0.0, 10.0, "s",
              "setpoints stamped further ahead of the vehicle clock are dropped",
              key="firmware.setpoint_max_ahead_s"),
    Parameter("SP_MAX_AGE", _REAL, 1.0, 0.05, 60.0, "s",
              "setpoints stamped further behind the vehicle clock are dropped",
              key="firmware.setpoint_max_age_s"),
    *(Parameter(name, _REAL, default, low, high, unit, f"POSHOLD: {text}",
                key=f"firmware.poshold_{field}", faces=("sil",))
      for name, default, low, high, unit, text, field in _HOLD),
    *(Parameter(name, _REAL, hz, 0.0, 50.0, "Hz", f"GCS rate of {msg}")
      for name, msg, hz in _RATES),
    Parameter("WP_SPEED", _REAL, 2.0, 0.1, 20.0, "m/s", "GUIDED speed limit (ArduPilot Rover)",
              key="ardupilot.face_wp_speed_mps", faces=("ardupilot",)),
)
BY_NAME = {p.name: p for p in PARAMETERS}

"""The vehicle's flight modes as MAVLink numbers them (docs/ground-stations.md, "Identity").

The SIL vehicle says it is an ArduPilot vehicle (HEARTBEAT.autopilot
MAV_AUTOPILOT_ARDUPILOTMEGA): its modes are numbered, its parameters encoded and its
hold behaves as ArduPilot's firmware of its type does, ArduPilot Rover for a surface
boat and ArduSub for a submarine, so every ground station maps them with the tables it
already has for that firmware. ``FIRMWARE_MODES`` holds each firmware's whole list
(so a refusal names the mode asked for); the vehicle has three of them, ``MODES``:
GUIDED (the companion's setpoints), the hold mode (Rover's HOLD, ArduSub's POSHOLD) and
MANUAL (no sticks in the SIL: motors off, it drifts).

A mode change comes in one of these forms, each decoded here into one of the abstract
modes (the firmware's state machine, sil/vehicle/firmware/state.py: "HOLD", "GUIDED",
"MANUAL") or refused with the reason, never guessed:

- MAV_CMD_DO_SET_MODE / SET_MODE with CUSTOM_MODE_ENABLED and an ArduPilot number
  (param3, the sub mode, 0): MAVProxy, QGroundControl, Mission Planner and MAVSDK (to
  an ArduPilot vehicle) send this;
- MAV_CMD_DO_SET_MODE with PX4's main mode AUTO (4) and a sub mode (param3 not 0), as
  MAVSDK sends to a vehicle it takes for PX4: AUTO_LOITER is the hold; every other sub
  mode is refused. A PX4 main mode without sub mode cannot be told from an ArduPilot
  number and is read as one, as the HEARTBEAT says;
- MAV_CMD_DO_SET_STANDARD_MODE (MAV_STANDARD_MODE): POSITION_HOLD where the hold mode
  holds position (ArduSub's POSHOLD; Rover's HOLD drifts, and its LOITER is not here);
- MAV_CMD_NAV_LOITER_UNLIM: the hold where it holds position (ArduSub does the same);
- MAV_CMD_NAV_RETURN_TO_LAUNCH: no vehicle here has RTL (ArduSub has none; this Rover
  has no RTL mode): refused.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as _mav

# ArduPilot's custom_mode numbers: {number: name}, the firmware's whole list
FIRMWARE_MODES = {
    "surface_boat": {0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 6: "FOLLOW",
                     7: "SIMPLE", 8: "DOCK", 9: "CIRCLE", 10: "AUTO", 11: "RTL",
                     12: "SMART_RTL", 15: "GUIDED", 16: "INITIALISING"},          # Rover
    "submarine": {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 7: "CIRCLE",
                  9: "SURFACE", 16: "POSHOLD", 19: "MANUAL", 20: "MOTOR_DETECT",
                  21: "SURFTRAK"},                                                 # ArduSub
}
# the modes the vehicle has: {firmware name: number}, and the firmware's hold mode
CUSTOM_MODES = {
    "surface_boat": {"MANUAL": 0, "HOLD": 4, "GUIDED": 15},
    "submarine": {"MANUAL": 19, "POSHOLD": 16, "GUIDED": 4},
}
HOLD_NAME = {"surface_boat": "HOLD", "submarine": "POSHOLD"}
# the hold mode holds position (station keeping) on this type: ArduSub's POSHOLD does
HOLD_HOLDS_POSITION = {"surface_boat": False, "submarine": True}

CMD_DO_SET_MODE = _mav.MAV_CMD_DO_SET_MODE                      # 176
CMD_SET_STANDARD_MODE = _mav.MAV_CMD_DO_SET_STANDARD_MODE       # 262
CMD_LOITER_UNLIM = _mav.MAV_CMD_NAV_LOITER_UNLIM                # 17
CMD_RETURN_TO_LAUNCH = _mav.MAV_CMD_NAV_RETURN_TO_LAUNCH        # 20
MSG_SET_MODE = _mav.MAVLINK_MSG_ID_SET_MODE  # COMMAND_ACK.command for a SET_MODE message (as ArduPilot)
MODE_COMMANDS = frozenset({CMD_DO_SET_MODE, MSG_SET_MODE, CMD_SET_STANDARD_MODE,
                           CMD_LOITER_UNLIM, CMD_RETURN_TO_LAUNCH})
MODE_FLAG_CUSTOM = _mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

# PX4's custom mode (px4_custom_mode.h): main mode AUTO and its sub modes
PX4_MAIN_AUTO = 4
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                7: "RTGS", 8: "FOLLOW_TARGET", 9: "PRECLAND"}
PX4_AUTO_LOITER = 3
STANDARD_MODES = {getattr(_mav, n): n[len("MAV_STANDARD_MODE_"):] for n in dir(_mav)
                  if n.startswith("MAV_STANDARD_MODE_") and not n.endswith("ENUM_END")}


def abstract_mode(vehicle_type: str, firmware_name: str) -> str:
    """The state machine's mode ("HOLD", "GUIDED", "MANUAL") of one of ``MODES``."""
    return "HOLD" if firmware_name == HOLD_NAME[vehicle_type] else firmware_name


def firmware_name(vehicle_type: str, mode: str) -> str:
    """The firmware's name of an abstract mode ("HOLD" -> "POSHOLD" on a submarine)."""
    return HOLD_NAME[vehicle_type] if mode == "HOLD" else mode


def _whole(x: float) -> int | None:
    return int(x) if math.isfinite(x) and x == int(x) and 0 <= x < 2**32 else None


def _custom(vehicle_type: str, number: int) -> tuple[str | None, str]:
    name = FIRMWARE_MODES[vehicle_type].get(number)
    if name is None:
        return None, f"Mode {number} unknown"
    if name not in CUSTOM_MODES[vehicle_type]:
        return None, f"Mode {name} ({number}) not available"
    return abstract_mode(vehicle_type, name), ""


def _position_hold(vehicle_type: str, asked: str) -> tuple[str | None, str]:
    if HOLD_HOLDS_POSITION[vehicle_type]:
        return "HOLD", ""
    return None, f"{asked}: no position hold (HOLD drifts)"


def requested_mode(vehicle_type: str, command: int, params) -> tuple[str | None, str]:
    """(abstract mode, "") a mode command asks for, or (None, why it is refused).
    ``command``: a MODE_COMMANDS member; ``params``: its param1..param7 (SET_MODE:
    base_mode, custom_mode)."""
    if command == CMD_RETURN_TO_LAUNCH:
        return None, "RTL not available on this vehicle"
    if command == CMD_LOITER_UNLIM:
        return _position_hold(vehicle_type, "Loiter")
    if command == CMD_SET_STANDARD_MODE:
        std = _whole(params[0])
        name = STANDARD_MODES.get(std, f"{params[0]:g}")
        if std == _mav.MAV_STANDARD_MODE_POSITION_HOLD:
            return _position_hold(vehicle_type, "POSITION_HOLD")
        return None, f"Standard mode {name} not available"
    base, custom, sub = (_whole(p) for p in params[:3])
    if base is None or not base & MODE_FLAG_CUSTOM:
        return None, f"Mode: base_mode {params[0]:g} lacks CUSTOM_MODE"
    if custom is None or sub is None:
        return None, f"Mode {params[1]:g}/{params[2]:g}: not a mode number"
    if command == MSG_SET_MODE or not sub:           # ArduPilot's form (sub mode 0)
        return _custom(vehicle_type, custom)
    if custom != PX4_MAIN_AUTO:                      # PX4's form: only AUTO has sub modes
        return None, f"Mode {custom}/{sub}: no such PX4 mode"
    if sub == PX4_AUTO_LOITER:
        return "HOLD", ""
    return None, f"PX4 mode AUTO_{PX4_AUTO_SUB.get(sub, sub)} not available"

"""MAVLink 2 face of a vehicle's flight controller (docs/design.md section 4): what a ground
station or a companion computer sends it, and what it answers.

Like comms/mavlink_codec.py this is MAVLink-only code (pymavlink's common dialect);
the vehicle's logic (sil/vehicle/firmware) sees typed requests and SI units.

One identity, told the same way everywhere: the vehicle is an ArduPilot vehicle
(HEARTBEAT.autopilot MAV_AUTOPILOT_ARDUPILOTMEGA) of its type, ArduPilot Rover for a
surface boat (MAV_TYPE_SURFACE_BOAT, 11: HOLD 4, GUIDED 15) and ArduSub for a submarine
(MAV_TYPE_SUBMARINE, 12: POSHOLD 16 is its hold, GUIDED 4): the mode numbers
(comms/mavlink_modes.py), the parameter encoding (C-cast: an INT32 parameter's
PARAM_VALUE.param_value is the number as a float, as ArduPilot sends it and as MAVSDK,
MAVProxy and QGroundControl read an ArduPilot vehicle's; AUTOPILOT_VERSION says so
with MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), the mission (item 0 is home,
waypoints in the relative-altitude frames) and the hold's behaviour are that
firmware's. base_mode always has CUSTOM_MODE_ENABLED, plus SAFETY_ARMED when armed
and GUIDED_ENABLED in GUIDED. The common dialect of pymavlink 2.4.50 has
MAV_CMD_DO_SET_STANDARD_MODE (served) but no AVAILABLE_MODES / CURRENT_MODE messages,
so those are not sent.
"""
from __future__ import annotations

import math
import struct
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_codec import MAV_TYPES, MavlinkCodec
from comms.mavlink_codec import _global_from_local as global_from_local
from comms.mavlink_modes import (CMD_DO_SET_MODE, CUSTOM_MODES, HOLD_NAME, MODE_FLAG_CUSTOM,
                                 MSG_SET_MODE, firmware_name)
from comms.mavlink_telemetry import TelemetryEncoder
from comms.statustext import chunks

__all__ = ["CMD_DO_SET_MODE", "CUSTOM_MODES", "HOLD_NAME", "MODE_FLAG_CUSTOM", "MSG_SET_MODE",
           "global_from_local"]

CMD_ARM_DISARM = _mav.MAV_CMD_COMPONENT_ARM_DISARM              # 400
CMD_SET_MESSAGE_INTERVAL = _mav.MAV_CMD_SET_MESSAGE_INTERVAL    # 511
CMD_REQUEST_MESSAGE = _mav.MAV_CMD_REQUEST_MESSAGE              # 512
CMD_REQUEST_CAPABILITIES = _mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES  # 520
CMD_GET_HOME_POSITION = _mav.MAV_CMD_GET_HOME_POSITION          # 410 (MAVProxy asks every 2 s)
CMD_SHUTDOWN = _mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN           # 246; param1 2 = shut down
MODE_FLAG_ARMED = _mav.MAV_MODE_FLAG_SAFETY_ARMED          # HEARTBEAT.base_mode: armed

RESULTS = {"accepted": _mav.MAV_RESULT_ACCEPTED, "denied": _mav.MAV_RESULT_DENIED,
           "failed": _mav.MAV_RESULT_FAILED, "unsupported": _mav.MAV_RESULT_UNSUPPORTED,
           "temporarily_rejected": _mav.MAV_RESULT_TEMPORARILY_REJECTED}
SEVERITY = {"critical": _mav.MAV_SEVERITY_CRITICAL, "warning": _mav.MAV_SEVERITY_WARNING,
            "notice": _mav.MAV_SEVERITY_NOTICE, "info": _mav.MAV_SEVERITY_INFO}
SYSTEM_STATUS = {"standby": _mav.MAV_STATE_STANDBY, "active": _mav.MAV_STATE_ACTIVE,
                 "critical": _mav.MAV_STATE_CRITICAL}
PARAM_TYPES = {"REAL32": _mav.MAV_PARAM_TYPE_REAL32, "INT32": _mav.MAV_PARAM_TYPE_INT32}

# Streams a GCS can set by SET_MESSAGE_INTERVAL (message id -> name) and by the older
# REQUEST_DATA_STREAM (stream id -> names, grouped as ArduPilot groups them).
STREAM_IDS = {0: "HEARTBEAT", 1: "SYS_STATUS", 2: "SYSTEM_TIME", 24: "GPS_RAW_INT",
              30: "ATTITUDE", 32: "LOCAL_POSITION_NED", 33: "GLOBAL_POSITION_INT",
              49: "GPS_GLOBAL_ORIGIN", 74: "VFR_HUD", 141: "ALTITUDE", 242: "HOME_POSITION",
              245: "EXTENDED_SYS_STATE", 331: "ODOMETRY"}
STREAM_NUMBERS = {name: mid for mid, name in STREAM_IDS.items()}
DATA_STREAMS = {
    _mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    _mav.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    _mav.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    _mav.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
}
DATA_STREAMS[_mav.MAV_DATA_STREAM_ALL] = tuple(n for g in DATA_STREAMS.values() for n in g)
# the messages a vehicle sends once on MAV_CMD_REQUEST_MESSAGE (the streams and these)
REQUESTABLE_IDS = {**STREAM_IDS, 148: "AUTOPILOT_VERSION"}

# what the plant reads besides setpoints (a receiver's ``wanted`` set)
VEHICLE_REQUESTS = frozenset({
    "SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_COUNT", "MISSION_ITEM_INT",
    "MISSION_CLEAR_ALL", "MISSION_ACK", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL",
    "NAMED_VALUE_FLOAT"})
MISSION_ITEM_WAYPOINT = _mav.MAV_CMD_NAV_WAYPOINT
MISSION_FRAME = _mav.MAV_FRAME_GLOBAL_INT      # what the companion uploads (absolute altitude)
FRAME_RELATIVE = _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT   # what the vehicle serves, as ArduPilot
# frames an uploaded waypoint may be in (lat/lon [deg * 1e7]): absolute / relative altitude,
# the _INT frames and the older float ones MAVProxy and QGroundControl also put in MISSION_ITEM_INT
MISSION_FRAMES = {_mav.MAV_FRAME_GLOBAL_INT: "absolute", _mav.MAV_FRAME_GLOBAL: "absolute",
                  _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "relative",
                  _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: "relative"}
MISSION_RESULTS = {"accepted": _mav.MAV_MISSION_ACCEPTED, "denied": _mav.MAV_MISSION_DENIED,
                   "error": _mav.MAV_MISSION_ERROR, "invalid_sequence": _mav.MAV_MISSION_INVALID_SEQUENCE,
                   "no_space": _mav.MAV_MISSION_NO_SPACE, "unsupported": _mav.MAV_MISSION_UNSUPPORTED}
MISSION_TYPE_MISSION = _mav.MAV_MISSION_TYPE_MISSION


class Command(NamedTuple):
    """COMMAND_LONG / COMMAND_INT, or a message answered like one (SET_MODE)."""

    command: int
    params: tuple[float, ...]   # param1..param7 (COMMAND_INT: x, y as given, z)
    target_system: int
    target_component: int


class ParamRequest(NamedTuple):
    kind: str                   # "list" | "read" | "set"
    name: str = ""              # read by name (index -1) / set
    index: int = -1
    value: float = math.nan
    param_type: int = 0


class MissionRequest(NamedTuple):
    kind: str                   # "list" | "item" | "count" | "upload_item" | "clear" | "ack"
    seq: int = 0
    count: int = 0
    mission_type: int = 0
    item: tuple = ()            # upload_item: (frame, command, x_e7, y_e7, z)
    legacy: bool = False        # MISSION_REQUEST (float items) rather than MISSION_REQUEST_INT


class FtpRequest(NamedTuple):
    """MAVLink FTP (FILE_TRANSFER_PROTOCOL): not served; answered with a NAK so a GCS
    falls back to the parameter and mission protocols at once."""

    seq: int
    opcode: int
    session: int = 0            # echoed: MAVProxy routes a reply to its operation by it


class NamedValue(NamedTuple):
    """NAMED_VALUE_FLOAT from the companion, forwarded to a ground station."""

    name: str
    value: float
    time_boot_ms: int


class Text(NamedTuple):
    """STATUSTEXT from the companion (its ``severity`` a SEVERITY name, the nearest one
    at or above what it sent; ``text_id`` / ``chunk_seq``: a chunk of a long one,
    comms/statustext.py), forwarded to a ground station."""

    severity: str
    text: str
    text_id: int = 0
    chunk_seq: int = 0


def text_chunk(msg: Any) -> tuple[int, int]:
    """(id, chunk_seq) of a STATUSTEXT; (0, 0) without MAVLink 2's extensions (then
    ``msg.id`` is the message id, 253, as MAVProxy notes: chunk_seq says which)."""
    seq = getattr(msg, "chunk_seq", None)
    return (0, 0) if seq is None else (int(msg.id), int(seq))


class StreamRequest(NamedTuple):
    names: tuple[str, ...]
    rate_hz: float              # 0: stop


def _text(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def parse_request(msg: Any) -> Command | ParamRequest | MissionRequest | StreamRequest | Text | None:
    """A typed request from a GCS or companion message; None for anything else."""
    kind = msg.get_type()
    if kind == "COMMAND_LONG":
        return Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                     msg.param6, msg.param7), msg.target_system, msg.target_component)
    if kind == "COMMAND_INT":
        return Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4,
                                     float(msg.x), float(msg.y), msg.z),
                       msg.target_system, msg.target_component)
    if kind == "SET_MODE":   # answered as MAV_CMD_DO_SET_MODE, acked with command = 11
        return Command(MSG_SET_MODE, (float(msg.base_mode), float(msg.custom_mode)) + (0.0,) * 5,
                       msg.target_system, 0)
    if kind == "PARAM_REQUEST_LIST":
        return ParamRequest("list")
    if kind == "PARAM_REQUEST_READ":
        return ParamRequest("read", _text(msg.param_id), msg.param_index)
    if kind == "PARAM_SET":
        return ParamRequest("set", _text(msg.param_id), -1, msg.param_value, msg.param_type)
    if kind == "MISSION_REQUEST_LIST":
        return MissionRequest("list", mission_type=msg.mission_type)
    if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        return MissionRequest("item", msg.seq, mission_type=msg.mission_type,
                              legacy=kind == "MISSION_REQUEST")
    if kind == "MISSION_COUNT":
        return MissionRequest("count", count=msg.count, mission_type=msg.mission_type)
    if kind == "MISSION_ITEM_INT":
        return MissionRequest("upload_item", msg.seq, mission_type=msg.mission_type,
                              item=(msg.frame, msg.command, msg.x, msg.y, msg.z))
    if kind == "MISSION_CLEAR_ALL":
        return MissionRequest("clear", mission_type=msg.mission_type)
    if kind == "MISSION_ACK":
        return MissionRequest("ack", mission_type=msg.mission_type)
    if kind == "FILE_TRANSFER_PROTOCOL":
        payload = bytes(msg.payload)
        return FtpRequest(payload[0] | payload[1] << 8, payload[3], payload[2])
    if kind == "NAMED_VALUE_FLOAT":
        return NamedValue(_text(msg.name), msg.value, msg.time_boot_ms)
    if kind == "STATUSTEXT":   # lower MAV_SEVERITY is graver; anything graver is critical
        names = [n for n, v in sorted(SEVERITY.items(), key=lambda kv: kv[1]) if v <= msg.severity]
        return Text(names[-1] if names else "critical", _text(msg.text), *text_chunk(msg))
    if kind == "REQUEST_DATA_STREAM":
        names = DATA_STREAMS.get(msg.req_stream_id, ())
        return StreamRequest(names, float(msg.req_message_rate) if msg.start_stop else 0.0)
    return None


def request_target(msg: Any) -> tuple[int, int] | None:
    """(target_system, target_component) of a request, None if it has none (broadcast)."""
    ts = getattr(msg, "target_system", None)
    return None if ts is None else (ts, getattr(msg, "target_component", 0))


class VehicleCodec(TelemetryEncoder, MavlinkCodec):
    """Encoder of a flight controller's answers and telemetry (one component).

    Rare messages are packed by pymavlink in this component's sequence; their field
    conversions (SI -> MAVLink units) are commented where they happen (the telemetry's
    in comms/mavlink_telemetry.py)."""

    def __init__(self, system_id: int, component_id: int, vehicle_type: str,
                 stock: bool = False):
        """``stock``: the face of a stock ArduPilot Rover (sil/vehicle/faces/ardupilot.py);
        either face says ArduPilot (the module's doc), so nothing here differs by it."""
        super().__init__(system_id, component_id)
        self.autopilot = _mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        self.stock = stock
        if vehicle_type not in CUSTOM_MODES:
            raise ValueError(f"vehicle type {vehicle_type!r} not one of {sorted(CUSTOM_MODES)}")
        self.vehicle_type = vehicle_type
        self.mav_type = MAV_TYPES[vehicle_type]
        self.modes = CUSTOM_MODES[vehicle_type]
        self._text_id = 0   # STATUSTEXT chunk sequences sent

    def pack(self, msg: Any) -> bytes:
        mav = self.mav
        packet = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(packet)
        return packet

    def mode_number(self, mode_name: str) -> int:
        """custom_mode of an abstract mode ("HOLD", "GUIDED" or "MANUAL")."""
        return self.modes[firmware_name(self.vehicle_type, mode_name)]

    def vehicle_heartbeat(self, armed: bool, mode_name: str, status: str) -> bytes:
        base = _mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= _mav.MAV_MODE_FLAG_SAFETY_ARMED
        if mode_name == "GUIDED":
            base |= _mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return self.pack(self.mav.heartbeat_encode(self.mav_type, self.autopilot, base,
                                                   self.mode_number(mode_name), SYSTEM_STATUS[status]))

    def command_ack(self, command: int, result: str, target: tuple[int, int]) -> bytes:
        return self.pack(self.mav.command_ack_encode(command, RESULTS[result], 0, 0, *target))

    def statustext(self, severity: str, text: str) -> list[bytes]:
        """The packets of ``text``: one, or MAVLink 2 chunks if it is longer than 50
        bytes (comms/statustext.py), so it arrives whole."""
        self._text_id += 1
        return [self.pack(self.mav.statustext_encode(SEVERITY[severity], raw, text_id, seq))
                for text_id, seq, raw in chunks(text, self._text_id)]

    def param_value(self, name: str, value: float, kind: str, count: int, index: int) -> bytes:
        """PARAM_VALUE, C-cast encoded: param_value is the value as a float, an INT32
        one's too (the whole number, not its bits)."""
        return self.pack(self.mav.param_value_encode(name.encode("ascii"), float(value),
                                                     PARAM_TYPES[kind], count, index))

    def command_long(self, target: tuple[int, int], command: int, *params: float) -> bytes:
        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        return self.pack(self.mav.command_long_encode(*target, command, 0, *p))

    def ftp_nak(self, request: FtpRequest, target: tuple[int, int]) -> bytes:
        """FTP NAK (opcode 129) of ``request``, error FileNotFound (10), in its session
        and with the next sequence number (as ArduPilot answers: MAVProxy matches a reply
        to its operation by both, and falls back to PARAM_REQUEST_LIST at once)."""
        payload = [0] * 251
        seq = (request.seq + 1) % 65536
        payload[0:8] = [seq & 0xFF, seq >> 8, request.session & 0xFF, 129, 1, request.opcode, 0, 0]
        payload[12] = 10
        return self.pack(self.mav.file_transfer_protocol_encode(0, *target, payload))

    def named_value(self, value: NamedValue) -> bytes:
        return self.pack(self.mav.named_value_float_encode(
            value.time_boot_ms, value.name.encode("ascii", "replace")[:10], value.value))

    def mission_count(self, count: int, target: tuple[int, int], mission_type: int = 0) -> bytes:
        return self.pack(self.mav.mission_count_encode(*target, count, mission_type))

    def mission_request_int(self, seq: int, target: tuple[int, int]) -> bytes:
        return self.pack(self.mav.mission_request_int_encode(*target, seq, MISSION_TYPE_MISSION))

    def mission_ack(self, result: str, target: tuple[int, int], mission_type: int = 0) -> bytes:
        return self.pack(self.mav.mission_ack_encode(*target, MISSION_RESULTS[result], mission_type))

    def mission_item(self, seq: int, count: int, lat_e7: int, lon_e7: int, alt_m: float,
                     target: tuple[int, int], legacy: bool = False,
                     relative: bool = False) -> bytes:
        """Waypoint ``seq`` of a mission; ``alt_m`` above mean sea level, or above home
        with ``relative`` (the relative-altitude frames, as ArduPilot serves them)."""
        if legacy:  # MISSION_REQUEST: float degrees
            frame = _mav.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else _mav.MAV_FRAME_GLOBAL
            return self.pack(self.mav.mission_item_encode(
                *target, seq, frame, MISSION_ITEM_WAYPOINT, 0, 1, 0, 0, 0, 0,
                lat_e7 * 1e-7, lon_e7 * 1e-7, alt_m, MISSION_TYPE_MISSION))
        return self.pack(self.mav.mission_item_int_encode(
            *target, seq, FRAME_RELATIVE if relative else MISSION_FRAME, MISSION_ITEM_WAYPOINT,
            0, 1, 0, 0, 0, 0, lat_e7, lon_e7, alt_m, MISSION_TYPE_MISSION))


def bytewise_int(value: float) -> int | None:
    """The INT32 a client that encodes parameters bytewise (not C-cast) meant by
    ``value``, when the float's bits read as a small whole number (|n| < 2**23: a
    subnormal or zero float), else None. For a refusal's text only: never applied."""
    if not (value == 0.0 or (math.isfinite(value) and abs(value) < 1.2e-38)):
        return None
    n = struct.unpack("<i", struct.pack("<f", value))[0]
    return n if n and abs(n) < 2**23 else None


def crc_extra_of(frame: bytes) -> int:
    """CRC_EXTRA of the message in an unsigned MAVLink 2 frame (for signing it)."""
    return _mav.mavlink_map[frame[7] | frame[8] << 8 | frame[9] << 16].crc_extra

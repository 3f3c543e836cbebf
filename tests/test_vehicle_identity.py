"""One identity, told consistently, and every command either done or refused
(docs/ground-stations.md, "Identity" and "Commands").

The vehicle says ArduPilot (HEARTBEAT.autopilot) with the numbering of its type's
firmware (Rover, ArduSub), the C-cast parameter encoding (AUTOPILOT_VERSION says so and
PARAM_VALUE does it), and every form of mode command a ground station sends is either
carried out (ACCEPTED, the mode after the ACK the one asked for) or refused (DENIED,
its reason in a STATUSTEXT before the ACK, the mode unchanged). Hostile values too.
"""
from __future__ import annotations

import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from comms.mavlink_modes import FIRMWARE_MODES, requested_mode
from comms.mavlink_vehicle import VehicleCodec, parse_request
from runtime.config import load_scenario
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.state import Mode
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.server import VehicleServer

from conftest import PAPER

GCS = (255, 190)
DO_SET_MODE, SET_MODE = mav.MAV_CMD_DO_SET_MODE, mav.MAVLINK_MSG_ID_SET_MODE
STANDARD, LOITER, RTL = (mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_CMD_NAV_LOITER_UNLIM,
                         mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
NAN, INF = float("nan"), float("inf")


def _decode(packets):
    rx = mav.MAVLink(None)
    return [m for p in packets for m in [rx.parse_char(p)] if m is not None]


def _server(vehicle_type: str):
    loaded = load_scenario(PAPER / "strategy2-event.toml", [f"mavlink.vehicle_type={vehicle_type}"])
    fc = flight_controller(loaded, 1)
    codecs = {n: VehicleCodec(1, 1, vehicle_type) for n in ("companion", "gcs")}
    rates = {"companion": StreamRates({}), "gcs": StreamRates({})}
    return VehicleServer(fc, codecs, rates, wall=time.monotonic), fc


def _send(server, encode, t_s: float = 1.0):
    m = mav.MAVLink(None, *GCS)
    msg = mav.MAVLink(None).parse_char(encode(m).pack(m))
    server.handle("gcs", parse_request(msg), GCS, t_s)
    return _decode(server.take("gcs"))


@pytest.mark.parametrize("vehicle_type", ["surface_boat", "submarine"])
@pytest.mark.parametrize("stock", [False, True])
def test_heartbeat_and_autopilot_version_say_ardupilot_and_the_c_cast_encoding(vehicle_type, stock):
    codec = VehicleCodec(3, 1, vehicle_type, stock)
    hb, = _decode([codec.vehicle_heartbeat(True, "GUIDED", "active")])
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == {"surface_boat": mav.MAV_TYPE_SURFACE_BOAT,
                       "submarine": mav.MAV_TYPE_SUBMARINE}[vehicle_type]
    assert FIRMWARE_MODES[vehicle_type][hb.custom_mode] == "GUIDED"
    hold, = _decode([codec.vehicle_heartbeat(False, "HOLD", "standby")])
    assert FIRMWARE_MODES[vehicle_type][hold.custom_mode] == \
        {"surface_boat": "HOLD", "submarine": "POSHOLD"}[vehicle_type]
    version, = _decode([codec.autopilot_version()])
    caps = version.capabilities
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_FTP                    # FTP gets a NAK
    assert caps & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and caps & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.uid == 3


def test_integer_parameters_travel_c_cast_and_a_bytewise_one_is_refused_saying_so():
    server, fc = _server("submarine")
    value, = [m for m in _send(server, lambda m: m.param_request_read_encode(1, 1, b"SYSID_THISMAV", -1))]
    assert value.param_type == mav.MAV_PARAM_TYPE_INT32 and value.param_value == 1.0
    echo = _send(server, lambda m: m.param_set_encode(1, 1, b"FS_ACTION", 1.0, mav.MAV_PARAM_TYPE_INT32))
    assert [m.param_value for m in echo if m.get_type() == "PARAM_VALUE"] == [1.0]
    assert fc.params.get("FS_ACTION") == 1.0
    bits_of_0 = struct.unpack("<f", struct.pack("<i", 0))[0]
    bits_of_1 = struct.unpack("<f", struct.pack("<i", 1))[0]         # 1.4e-45, as MAVSDK sent it
    out = _send(server, lambda m: m.param_set_encode(1, 1, b"FS_ACTION", bits_of_1, 6))
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert texts == ["FS_ACTION: 1 sent bytewise; params are C-cast"]
    assert [m.param_value for m in out if m.get_type() == "PARAM_VALUE"] == [1.0]   # unchanged
    out = _send(server, lambda m: m.param_set_encode(1, 1, b"FS_ACTION", bits_of_0, 6))
    assert fc.params.get("FS_ACTION") == 0.0           # 0 reads the same in both encodings
    for hostile in (NAN, INF, -INF, 1e38, -1.0, 2.5, struct.unpack("<f", b"\xff\xff\xff\x7f")[0]):
        out = _send(server, lambda m, v=hostile: m.param_set_encode(1, 1, b"FS_ACTION", v, 6))
        assert [m.get_type() for m in out] == ["STATUSTEXT", "PARAM_VALUE"]
        assert fc.params.get("FS_ACTION") == 0.0
    assert [(c.name, c.new) for c in fc.params.changes] == [("FS_ACTION", 1.0), ("FS_ACTION", 0.0)]


def _long(command, *params):
    p = (tuple(params) + (0.0,) * 7)[:7]
    return lambda m: m.command_long_encode(1, 1, command, 0, *p)


def _int(command, *params):
    p = (tuple(params) + (0.0,) * 4)[:4]
    return lambda m: m.command_int_encode(1, 1, 0, command, 0, 0, *p, 0, 0, 0.0)


# (vehicle type, mode before, request, command acked, mode after or None: refused, text)
FORMS = [
    # ArduPilot's custom modes: MAVProxy, QGroundControl, MAVSDK to an ArduPilot vehicle
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 1, 4), DO_SET_MODE, "HOLD", ""),
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 129, 4), DO_SET_MODE, "HOLD", ""),  # MAVSDK, armed
    ("surface_boat", "HOLD", _long(DO_SET_MODE, 1, 15), DO_SET_MODE, "GUIDED", ""),
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 1, 0), DO_SET_MODE, "MANUAL", ""),
    ("surface_boat", "GUIDED", lambda m: m.set_mode_encode(1, 1, 4), SET_MODE, "HOLD", ""),
    ("surface_boat", "GUIDED", _int(DO_SET_MODE, 1, 4), DO_SET_MODE, "HOLD", ""),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 16), DO_SET_MODE, "HOLD", ""),
    ("submarine", "HOLD", _long(DO_SET_MODE, 1, 4), DO_SET_MODE, "GUIDED", ""),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 19), DO_SET_MODE, "MANUAL", ""),
    ("submarine", "HOLD", lambda m: m.set_mode_encode(1, 1, 4), SET_MODE, "GUIDED", ""),
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 1, 11), DO_SET_MODE, None,
     "Mode RTL (11) not available"),                 # MAVSDK's RTL to a Rover
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 1, 10), DO_SET_MODE, None,
     "Mode AUTO (10) not available"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 9), DO_SET_MODE, None,
     "Mode SURFACE (9) not available"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 5), DO_SET_MODE, None, "Mode 5 unknown"),
    ("surface_boat", "GUIDED", lambda m: m.set_mode_encode(1, 1, 99), SET_MODE, None, "Mode 99 unknown"),
    # PX4's main/sub modes, as MAVSDK sends them to a vehicle it takes for PX4
    ("submarine", "GUIDED", _long(DO_SET_MODE, 129, 4, 3), DO_SET_MODE, "HOLD", ""),  # the issue's
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 129, 4, 3), DO_SET_MODE, "HOLD", ""),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 129, 4, 5), DO_SET_MODE, None,
     "PX4 mode AUTO_RTL not available"),
    ("surface_boat", "GUIDED", _long(DO_SET_MODE, 129, 4, 4), DO_SET_MODE, None,
     "PX4 mode AUTO_MISSION not available"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 129, 6, 1), DO_SET_MODE, None,
     "Mode 6/1: no such PX4 mode"),
    # standard modes; loiter; return to launch
    ("submarine", "GUIDED", _long(STANDARD, mav.MAV_STANDARD_MODE_POSITION_HOLD), STANDARD, "HOLD", ""),
    ("surface_boat", "GUIDED", _long(STANDARD, mav.MAV_STANDARD_MODE_POSITION_HOLD), STANDARD, None,
     "POSITION_HOLD: no position hold (HOLD drifts)"),
    ("submarine", "GUIDED", _long(STANDARD, mav.MAV_STANDARD_MODE_MISSION), STANDARD, None,
     "Standard mode MISSION not available"),
    ("submarine", "GUIDED", _long(LOITER), LOITER, "HOLD", ""),
    ("surface_boat", "GUIDED", _long(LOITER), LOITER, None, "Loiter: no position hold (HOLD drifts)"),
    ("surface_boat", "GUIDED", _long(RTL), RTL, None, "RTL not available on this vehicle"),
    ("submarine", "GUIDED", _long(RTL), RTL, None, "RTL not available on this vehicle"),
    # hostile values: never a mode
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, NAN), DO_SET_MODE, None, "Mode nan/0: not a mode"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, INF), DO_SET_MODE, None, "Mode inf/0: not a mode"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 16.5), DO_SET_MODE, None, "Mode 16.5/0: not a mode"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, -16), DO_SET_MODE, None, "Mode -16/0: not a mode"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 2.0**40), DO_SET_MODE, None, "not a mode number"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 16 + 2**32), DO_SET_MODE, None, "not a mode number"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, NAN, 16), DO_SET_MODE, None, "base_mode nan lacks"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, -1, 16), DO_SET_MODE, None, "base_mode -1 lacks"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 0, 16), DO_SET_MODE, None, "lacks CUSTOM_MODE"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, mav.MAV_MODE_AUTO_ARMED), DO_SET_MODE, None,
     "lacks CUSTOM_MODE"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 4, NAN), DO_SET_MODE, None, "Mode 4/nan: not a mode"),
    ("submarine", "GUIDED", _long(DO_SET_MODE, 1, 4, -3), DO_SET_MODE, None, "Mode 4/-3: not a mode"),
    ("submarine", "GUIDED", _long(STANDARD, NAN), STANDARD, None, "Standard mode nan not available"),
    ("submarine", "GUIDED", _long(STANDARD, 1e30), STANDARD, None, "Standard mode 1e+30 not available"),
    ("submarine", "GUIDED", _long(STANDARD, 1.5), STANDARD, None, "Standard mode 1.5 not available"),
    ("surface_boat", "GUIDED", lambda m: m.set_mode_encode(1, 0, 4), SET_MODE, None, "lacks CUSTOM_MODE"),
]


@pytest.mark.parametrize("vehicle_type, before, encode, command, after, text", FORMS)
def test_every_mode_command_is_done_or_refused_with_its_reason(vehicle_type, before, encode,
                                                                 command, after, text):
    server, fc = _server(vehicle_type)
    state = fc.state
    state.on_companion_heartbeat(0.0)
    state.arm(0.0)
    state.set_mode(Mode[before], 0.0)
    _decode(server.take("gcs"))
    out = _send(server, encode)
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1 and acks[0].command == command
    assert (acks[0].target_system, acks[0].target_component) == GCS
    if after is not None:
        assert acks[0].result == mav.MAV_RESULT_ACCEPTED
        assert state.mode.name == after                    # the mode after the ACK: the one asked
        assert not [m for m in out if m.get_type() == "STATUSTEXT" and m.severity <= 4]
    else:
        assert acks[0].result == mav.MAV_RESULT_DENIED
        assert state.mode.name == before                   # nothing happened
        kinds = [m.get_type() for m in out]
        reason = out[kinds.index("STATUSTEXT")]
        assert kinds.index("STATUSTEXT") < kinds.index("COMMAND_ACK")   # the reason first
        assert text in reason.text and reason.severity == mav.MAV_SEVERITY_WARNING
        assert server.refusals["commands"] == {"set_mode_denied": 1}


def test_a_mode_the_state_machine_refuses_is_not_acknowledged_as_done():
    """GUIDED while the companion is lost (a failsafe): DENIED with the state machine's
    reason, still HOLD."""
    server, fc = _server("submarine")
    state = fc.state
    state.on_companion_heartbeat(0.0)
    state.arm(0.0)
    state.set_mode(Mode.GUIDED, 0.0)
    state.check(10.0)                                    # companion heartbeat lost
    assert state.failsafe and state.mode == Mode.HOLD
    out = _send(server, _long(DO_SET_MODE, 1, 4), t_s=10.0)
    ack, = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert ack.result == mav.MAV_RESULT_DENIED and state.mode == Mode.HOLD
    assert any("companion lost" in m.text for m in out if m.get_type() == "STATUSTEXT")


@pytest.mark.parametrize("vehicle_type", ["surface_boat", "submarine"])
def test_every_firmware_number_decodes_to_a_mode_the_vehicle_has_or_a_reason(vehicle_type):
    for number in list(range(0, 40)) + [2**31, 2**32 - 1]:
        name, why = requested_mode(vehicle_type, DO_SET_MODE, (1.0, float(number), 0.0))
        assert (name is None) != (why == "")
        assert name in (None, "HOLD", "GUIDED", "MANUAL")
        assert len(why) <= 50 and all(" " <= c <= "~" for c in why)   # one STATUSTEXT


def test_sys_status_tells_the_simulated_sensors_and_no_battery():
    from types import SimpleNamespace
    from runtime.signals import Measurement
    from sil.vehicle.telemetry import TelemetryMaker
    codec = VehicleCodec(1, 1, "submarine")
    maker = TelemetryMaker.__new__(TelemetryMaker)
    maker.fc, maker.gate = SimpleNamespace(state=SimpleNamespace(failsafe=None)), None
    good = Measurement(0, 1.0, 2.0, 0.5, 1.0, 0.01)
    status, = _decode([codec.sys_status(maker.health(good), 0, 0)])
    sensors = (mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
               | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
               | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
               | mav.MAV_SYS_STATUS_PREARM_CHECK)
    assert status.onboard_control_sensors_present == sensors == status.onboard_control_sensors_health
    assert not status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_BATTERY
    assert (status.voltage_battery, status.battery_remaining, status.current_battery) == (65535, -1, -1)
    maker.fc.state.failsafe = "setpoint_timeout"
    maker.gate = SimpleNamespace(arm_refusal=lambda: "Arm: System not initialised")
    lost = good._replace(x_m=float("nan"), heading_rad=float("inf"))
    status, = _decode([codec.sys_status(maker.health(lost), 3, 10)])
    assert status.onboard_control_sensors_health == 0 and status.drop_rate_comm == 3000
    state, altitude, clock = _decode([codec.extended_sys_state(), codec.altitude(5, 0.0),
                                      codec.system_time(5, 1.7e9)])
    assert state.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert altitude.altitude_relative == 0.0 and clock.time_unix_usec == 1_700_000_000_000_000


def test_an_ftp_request_gets_a_nak_in_its_own_session_so_mavproxy_falls_back_at_once():
    server, _ = _server("submarine")
    request = [5, 0, 172, 4, 0, 0, 0, 0] + [0] * 243           # seq 5, session 172, OpenFileRO
    nak, = _send(server, lambda m: m.file_transfer_protocol_encode(0, 1, 1, request))
    assert (nak.target_system, nak.target_component) == GCS
    assert list(nak.payload[:6]) == [6, 0, 172, 129, 1, 4] and nak.payload[12] == 10
    hostile = [255, 255, 255, 255, 255, 255, 255, 255] + [255] * 243
    nak, = _send(server, lambda m: m.file_transfer_protocol_encode(0, 1, 1, hostile))
    assert list(nak.payload[:6]) == [0, 0, 255, 129, 1, 255]  # seq wraps; never served
    assert server.refusals["ftp"] == {"not_served": 2}

"""Each vehicle answers a ground station as a flight controller does.

A pymavlink ground station (system 255) on ``endpoints.gcs`` talks to a real-time
run of the three-vehicle paper scenario: heartbeats with the real state, parameters,
mission download, mode changes (HOLD stops the vehicle, GUIDED resumes), arming,
message intervals, refusals with COMMAND_ACK and STATUSTEXT. Every wait is bounded.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from conftest import PAPER, ROOT
from runtime.ports import free_port_base

HOLD, GUIDED = 4, 15           # ArduPilot Rover numbers (vehicle_type = surface_boat)
ARMED, GUIDED_FLAG = mav.MAV_MODE_FLAG_SAFETY_ARMED, mav.MAV_MODE_FLAG_GUIDED_ENABLED


class Gcs:
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mav = mav.MAVLink(None, 255, 190)
        self.rx = mav.MAVLink(None)
        self.rx.robust_parsing = True
        self.address: dict[int, tuple] = {}
        self.last: dict[tuple[int, str], object] = {}

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def send(self, sysid: int, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address[sysid])

    def recv(self, until, timeout_s: float = 10.0):
        """Messages until ``until(msg)`` is true; returns that message."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            for msg in self.rx.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                sysid = msg.get_srcSystem()
                self.address[sysid] = addr
                self.last[(sysid, msg.get_type())] = msg
                if until(msg):
                    return msg
        raise AssertionError(f"GCS: nothing matched in {timeout_s} s")

    def ack(self, sysid: int, command: int, timeout_s: float = 5.0):
        return self.recv(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == sysid
                         and m.command == command, timeout_s)


def _is(kind, sysid):
    return lambda m: m.get_type() == kind and m.get_srcSystem() == sysid


@pytest.fixture
def realtime_run(tmp_path):
    gcs = Gcs()
    out = tmp_path / "run"
    gcs.started = time.time()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "run", str(PAPER / "strategy2-event.toml"),
         "--mode", "realtime", "--duration", "40", "--out", str(out), "--quiet", "--no-plots",
         "--port-base", str(free_port_base([1, 2, 3])),
         "--set", f"endpoints.gcs=udp:127.0.0.1:{gcs.port}",
         "--set", "mavlink.vehicle_type=surface_boat"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield gcs, proc, out
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)
        gcs.sock.close()


def test_a_ground_station_watches_commands_and_tunes_every_vehicle(realtime_run):
    gcs, proc, out = realtime_run
    started = gcs.started
    for vid in (1, 2, 3):   # every vehicle shows up armed, in GUIDED, with its real mode
        hb = gcs.recv(lambda m, v=vid: _is("HEARTBEAT", v)(m) and m.get_srcComponent() == 1
                      and m.base_mode & ARMED, timeout_s=60)
        assert hb.custom_mode == GUIDED and hb.base_mode & GUIDED_FLAG
        assert hb.type == mav.MAV_TYPE_SURFACE_BOAT and hb.system_status == mav.MAV_STATE_ACTIVE

    # parameters: the whole list, a set that sticks, a set that is refused
    gcs.send(2, gcs.mav.param_request_list_encode(2, 1))
    values = {}
    first = gcs.recv(_is("PARAM_VALUE", 2))
    values[first.param_id] = first
    while len(values) < first.param_count:
        m = gcs.recv(_is("PARAM_VALUE", 2))
        values[m.param_id] = m
    assert {"INL_K_U", "FS_SP_TIMEOUT", "FS_ACTION", "MOT_TAU_U_MAX", "TEL_GPS_HZ"} <= set(values)
    assert sorted(m.param_index for m in values.values()) == list(range(first.param_count))
    gcs.send(2, gcs.mav.param_set_encode(2, 1, b"INL_K_U", 1600.0, mav.MAV_PARAM_TYPE_REAL32))
    echo = gcs.recv(lambda m: _is("PARAM_VALUE", 2)(m) and m.param_id == "INL_K_U")
    assert echo.param_value == 1600.0
    gcs.send(2, gcs.mav.param_set_encode(2, 1, b"SP_U_MAX", 1e30, mav.MAV_PARAM_TYPE_REAL32))
    text = gcs.recv(lambda m: _is("STATUSTEXT", 2)(m) and "SP_U_MAX" in m.text)
    assert "range" in text.text
    unchanged = gcs.recv(lambda m: _is("PARAM_VALUE", 2)(m) and m.param_id == "SP_U_MAX")
    assert unchanged.param_value == values["SP_U_MAX"].param_value

    # mission download: home, then the lane, as waypoints near the scenario's origin
    gcs.send(3, gcs.mav.mission_request_list_encode(3, 1, 0))
    count = gcs.recv(_is("MISSION_COUNT", 3)).count
    assert count > 10
    lats = []
    for seq in range(count):
        gcs.send(3, gcs.mav.mission_request_int_encode(3, 1, seq, 0))
        item = gcs.recv(lambda m, s=seq: _is("MISSION_ITEM_INT", 3)(m) and m.seq == s)
        # item 0 is home, as ArduPilot numbers a mission; all in the relative-altitude frame
        assert item.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and item.z == 0.0
        assert item.command == mav.MAV_CMD_NAV_WAYPOINT
        lats.append(item.x * 1e-7)
    assert max(abs(lat - 38.6936) for lat in lats) < 0.01          # within ~1 km
    assert max(lats) - min(lats) > 0.001                            # the 150 m legs

    # HOLD stops vehicle 1 (speed through the water); GUIDED resumes
    gcs.send(1, gcs.mav.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0))
    assert gcs.ack(1, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    gcs.recv(lambda m: _is("VFR_HUD", 1)(m) and m.airspeed < 0.1, timeout_s=25)
    stop_s = time.monotonic() - t0
    assert stop_s < 20
    assert gcs.recv(_is("HEARTBEAT", 1)).custom_mode == HOLD
    gcs.send(1, gcs.mav.set_mode_encode(1, 1, GUIDED))     # the older SET_MODE message
    assert gcs.ack(1, mav.MAVLINK_MSG_ID_SET_MODE).result == mav.MAV_RESULT_ACCEPTED
    gcs.recv(lambda m: _is("VFR_HUD", 1)(m) and m.airspeed > 0.5, timeout_s=15)

    # arming answered; unknown commands and bad arguments are refused with a reason
    gcs.send(3, gcs.mav.command_long_encode(3, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert gcs.ack(3, mav.MAV_CMD_COMPONENT_ARM_DISARM).result == mav.MAV_RESULT_ACCEPTED
    gcs.send(3, gcs.mav.command_long_encode(3, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
    assert gcs.ack(3, 31000).result == mav.MAV_RESULT_UNSUPPORTED
    gcs.send(3, gcs.mav.command_long_encode(3, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 99, 0, 0, 0, 0, 0))
    assert gcs.ack(3, mav.MAV_CMD_DO_SET_MODE).result == mav.MAV_RESULT_DENIED
    gcs.send(3, gcs.mav.command_long_encode(3, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            mav.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000, 0, 0, 0, 0, 0))
    assert gcs.ack(3, mav.MAV_CMD_SET_MESSAGE_INTERVAL).result == mav.MAV_RESULT_ACCEPTED
    gcs.send(3, gcs.mav.command_long_encode(3, 1, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                            0, 1, 0, 0, 0, 0, 0, 0))
    gcs.recv(_is("AUTOPILOT_VERSION", 3))
    for kind in ("SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
                 "ATTITUDE", "HOME_POSITION"):
        gcs.recv(_is(kind, 3), timeout_s=10)
    # the companion's CPF values, forwarded by the vehicle; MAVLink FTP answered with a NAK
    gamma = gcs.recv(lambda m: _is("NAMED_VALUE_FLOAT", 3)(m) and m.name == "gamma", timeout_s=10)
    assert 0.0 < gamma.value < 200.0
    gcs.send(3, gcs.mav.file_transfer_protocol_encode(0, 3, 1, [7, 0, 0, 4, 0, 0, 0, 0] + [0] * 243))
    nak = gcs.recv(_is("FILE_TRANSFER_PROTOCOL", 3))
    assert nak.payload[3] == 129 and nak.payload[0] == 8 and nak.payload[5] == 4
    gcs.send(3, gcs.mav.command_long_encode(3, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    assert gcs.ack(3, mav.MAV_CMD_GET_HOME_POSITION).result == mav.MAV_RESULT_ACCEPTED
    # a setpoint from the ground station is never obeyed (companion only)
    gcs.send(3, gcs.mav.set_position_target_local_ned_encode(
        0, 3, 1, mav.MAV_FRAME_BODY_NED, 1511, 0, 0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0.0))

    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert [(c["vehicle"], c["name"], c["new"]) for c in metrics["param_changes"]] == \
        [(2, "INL_K_U", 1600.0)]
    assert metrics["mavlink_drops"]["3"]["gcs"]["setpoint_from_non_companion"] == 1
    assert metrics["failsafe_events"] == []
    assert metrics["refused_commands"] >= 2
    # each refusal by vehicle, kind and reason
    assert metrics["refusals"]["2"]["params"] == {"set_out_of_range": 1}
    refused = metrics["refusals"]["3"]
    assert refused["commands"]["command_unsupported"] == 1 and refused["ftp"] == {"not_served": 1}
    assert refused["commands"]["set_mode_denied"] == 1 and metrics["refused_params"] == 1
    print(f"HOLD: water speed < 0.1 m/s after {stop_s:.1f} s")
    _gcs_tlog_reads_right(out / "mavlink" / "gcs-1.tlog", started)


def _gcs_tlog_reads_right(path, started: float) -> None:
    """The ground-station link's tlog as pymavlink's tools read it: wall-clock stamps,
    each message once (HEARTBEAT at 1 Hz), the GCS's requests but none of the companion's
    frames, and the modes as
    they were (mavflightmodes' way: mavutil's flightmode of the vehicle's heartbeats)."""
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(path))
    modes, stamps, beats, components = [], [], 0, set()
    while (m := log.recv_match()) is not None:
        stamps.append(m._timestamp)
        components.add((m.get_srcSystem(), m.get_srcComponent()))
        if m.get_type() == "HEARTBEAT":
            beats += m.get_srcSystem() == 1
            if not modes or modes[-1] != log.flightmode:
                modes.append(log.flightmode)
    assert started <= stamps[0] and stamps[-1] <= time.time() and stamps == sorted(stamps)
    span = stamps[-1] - stamps[0]
    assert components == {(1, 1), (255, 190)}     # the vehicle and the GCS, never the companion
    assert 0.8 * span <= beats <= 1.2 * span + 2
    assert modes[-3:] == ["GUIDED", "HOLD", "GUIDED"]


def test_signed_gcs_link_answers_only_signed_requests(tmp_path):
    """mavlink.signing with key files: the vehicle signs what it sends the GCS, answers
    a signed request and drops (and counts) an unsigned one."""
    from comms.mavlink_signing import generate_key_file, load_key, timestamp_now
    for name in ("companion.key", "gcs.key"):
        generate_key_file(tmp_path / name)
    key = load_key(tmp_path / "gcs.key")
    gcs = Gcs()
    for m in (gcs.mav, gcs.rx):      # as mavutil.setup_signing sets a link up
        m.signing.secret_key, m.signing.link_id = key, 0
        m.signing.timestamp = timestamp_now(time.time())
    gcs.mav.signing.sign_outgoing = True
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "run", str(PAPER / "strategy2-event.toml"),
         "--mode", "realtime", "--duration", "12", "--out", str(out), "--quiet", "--no-plots",
         "--port-base", str(free_port_base([1, 2, 3])),
         "--set", f"endpoints.gcs=udp:127.0.0.1:{gcs.port}", "--set", "mavlink.signing.enabled=true",
         "--set", f"mavlink.signing.companion_key_file={tmp_path / 'companion.key'}",
         "--set", f"mavlink.signing.gcs_key_file={tmp_path / 'gcs.key'}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        hb = gcs.recv(lambda m: _is("HEARTBEAT", 1)(m) and m.base_mode & ARMED, timeout_s=60)
        assert hb.get_signed() and gcs.rx.signing.badsig_count == 0
        unsigned = mav.MAVLink(None, 255, 190)
        request = (1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   0, 0, 0, 0, 0, 0)
        gcs.sock.sendto(unsigned.command_long_encode(*request).pack(unsigned), gcs.address[1])
        with pytest.raises(AssertionError):
            gcs.ack(1, mav.MAV_CMD_REQUEST_MESSAGE, timeout_s=2.0)
        gcs.send(1, gcs.mav.command_long_encode(*request))
        assert gcs.ack(1, mav.MAV_CMD_REQUEST_MESSAGE).result == mav.MAV_RESULT_ACCEPTED
        gcs.recv(_is("AUTOPILOT_VERSION", 1))
        _, err = proc.communicate(timeout=90)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=30)
        gcs.sock.close()
    drops = json.loads((out / "metrics.json").read_text())["mavlink_drops"]["1"]
    assert drops["gcs"]["signing_unsigned"] >= 1
    assert "signing_bad_signature" not in drops.get("companion", {})

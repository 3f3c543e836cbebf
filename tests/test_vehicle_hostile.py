"""Hostile input to the vehicle's services and to the ArduPilot-profile autopilot: every
bad value dropped and counted, nothing raised, nothing latched."""
from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.profiles.ardupilot import StockState
from comms.mavlink_udp import UdpEndpoint
from comms.mavlink_vehicle import VehicleCodec, parse_request
from runtime.config import load_scenario
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.links import FcLink
from sil.vehicle.server import VehicleServer

from conftest import PAPER

ORIGIN = (38.6936, -9.2080)


def _msg(encode):
    m = mav.MAVLink(None, 1, 1)
    rx = mav.MAVLink(None)
    return rx.parse_char(encode(m).pack(m))


def _stock_fed(*msgs):
    st = StockState(ORIGIN, 0.5, "estimate")
    for m in msgs:
        st.on_message(m, 100.0)
    return st


ORIGIN_MSG = _msg(lambda m: m.gps_global_origin_encode(386936000, -92080000, 0, 0))
GOOD_ATT = _msg(lambda m: m.attitude_encode(0, 0, 0, 0.5, 0, 0, 0.01))
GOOD_LPN = _msg(lambda m: m.local_position_ned_encode(0, 1.0, 2.0, 0, 1.2, 0.1, 0))


@pytest.mark.parametrize("bad", [
    _msg(lambda m: m.local_position_ned_encode(0, float("nan"), 2.0, 0, 1.0, 0, 0)),
    _msg(lambda m: m.local_position_ned_encode(0, 3e38, 3e38, 0, 1.0, 0, 0)),
    _msg(lambda m: m.local_position_ned_encode(0, 1.0, 2.0, 0, float("inf"), 0, 0)),
    _msg(lambda m: m.attitude_encode(0, 0, 0, float("nan"), 0, 0, 0)),
    _msg(lambda m: m.attitude_encode(0, 0, 0, 0.5, 0, 0, 1e9)),
    _msg(lambda m: m.gps_global_origin_encode(2**31 - 1, 0, 0, 0)),
    _msg(lambda m: m.gps_global_origin_encode(0, 0, 0, 0)),            # 4000 km away
])
def test_implausible_stock_state_is_dropped_and_never_used(bad):
    st = _stock_fed(ORIGIN_MSG, GOOD_ATT, GOOD_LPN, bad)
    assert sum(st.rejected.values()) == 1
    assert st.why_not(100.1) is None
    meas = st.measurement(0, (0.0, 0.0))
    assert (meas.x_m, meas.y_m, meas.heading_rad) == pytest.approx((1.0, 2.0, 0.5))
    assert all(math.isfinite(v) for v in meas[1:])


def test_stale_stock_state_gives_one_reason_kind():
    st = _stock_fed(ORIGIN_MSG, GOOD_ATT, GOOD_LPN)
    kinds = {st.why_not(100.0 + dt)[0] for dt in (0.6, 0.7, 0.8, 5.0)}
    assert kinds == {"LOCAL_POSITION_NED"}      # the text carries the age; the kind does not


def _server():
    loaded = load_scenario(PAPER / "strategy2-event.toml")
    fc = flight_controller(loaded, 1)
    codecs = {n: VehicleCodec(1, 1, "surface_boat") for n in ("companion", "gcs")}
    rates = {"companion": StreamRates({"HEARTBEAT": 1.0}), "gcs": StreamRates({"ATTITUDE": 4.0})}
    return VehicleServer(fc, codecs, rates, wall=time.monotonic), fc


def test_a_gcs_telemetry_parameter_changes_only_the_gcs_streams():
    server, fc = _server()
    set_hb = _msg(lambda m: m.param_set_encode(1, 1, b"TEL_HB_HZ", 0.0, 9))
    server.handle("gcs", parse_request(set_hb), (255, 190), 0.0)
    assert server.rates["companion"].rates["HEARTBEAT"] == 1.0   # the companion still sees modes
    assert server.rates["gcs"].rates["HEARTBEAT"] == 0.0


def test_only_global_waypoints_are_uploaded_and_a_bad_item_keeps_the_old_mission():
    server, _ = _server()
    count = _msg(lambda m: m.mission_count_encode(1, 1, 2, 0))
    server.handle("gcs", parse_request(count), (255, 190), 0.0)
    jump = _msg(lambda m: m.mission_item_int_encode(1, 1, 0, 6, mav.MAV_CMD_DO_JUMP, 0, 1,
                                                    0, 0, 0, 0, 0, 0, 0, 0))
    server.handle("gcs", parse_request(jump), (255, 190), 0.0)
    assert server.mission.items == [] and not server.mission.uploading("gcs")
    late = _msg(lambda m: m.mission_item_int_encode(1, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0))
    server.handle("gcs", parse_request(late), (255, 190), 0.0)     # no upload: ignored, no ack
    acks = [p for p in server.take("gcs") if p[7] == mav.MAVLINK_MSG_ID_MISSION_ACK]
    assert len(acks) == 1
    assert server.refusals["mission"] == {"unsupported": 1, "no_upload": 1}


def test_forwarded_names_are_bounded():
    server, _ = _server()
    for k in range(500):
        nvf = _msg(lambda m, k=k: m.named_value_float_encode(0, f"n{k}".encode(), 1.0))
        server.handle("companion", parse_request(nvf), (1, 191), 0.0)
    assert len(server.named_values) == 16
    assert server.refusals["named_values"] == {"too_many_names": 500 - 16}


def test_every_refused_command_and_parameter_request_is_counted_by_reason():
    server, fc = _server()
    requests = [
        lambda m: m.param_set_encode(1, 1, b"SP_U_MAX", 1e9, 9),
        lambda m: m.param_set_encode(1, 1, b"SP_U_MAX", float("nan"), 9),
        lambda m: m.param_set_encode(1, 1, b"NO_SUCH", 1.0, 9),
        lambda m: m.param_set_encode(1, 1, b"FS_ACTION", 0.5, 6),
        lambda m: m.param_set_encode(1, 1, b"SP_U_MAX", 3.0, 9),             # accepted
        lambda m: m.param_request_read_encode(1, 1, b"NO_SUCH", -1),
        lambda m: m.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0),
        lambda m: m.command_long_encode(1, 1, 400, 0, 7, 0, 0, 0, 0, 0, 0),  # arm: param1 7
        lambda m: m.command_long_encode(1, 1, 176, 0, 1, 99, 0, 0, 0, 0, 0),  # mode 99
        lambda m: m.command_long_encode(1, 1, 176, 0, 1, 99, 0, 0, 0, 0, 0),
        lambda m: m.command_long_encode(1, 1, 511, 0, 9999, 1e5, 0, 0, 0, 0, 0),
        lambda m: m.file_transfer_protocol_encode(0, 1, 1, [0] * 251),
    ]
    for encode in requests:
        server.handle("gcs", parse_request(_msg(encode)), (255, 190), 1.0)
    assert server.refusals["params"] == {"set_out_of_range": 1, "set_not_finite": 1,
                                         "set_unknown": 1, "set_not_whole": 1, "read_unknown": 1}
    assert server.refusals["commands"] == {"command_unsupported": 1, "arm_disarm_denied": 1,
                                           "set_mode_denied": 2, "message_interval_denied": 1}
    assert server.refused_commands == 5 and server.refusals["ftp"] == {"not_served": 1}
    assert fc.params.get("SP_U_MAX") == 3.0 and [c.name for c in fc.params.changes] == ["SP_U_MAX"]


def test_companion_link_takes_one_mavlink2_frame_from_its_component_only():
    with UdpEndpoint("127.0.0.1", 0) as peer_ep:
        link = FcLink("companion", 1, UdpEndpoint("127.0.0.1", 0, "127.0.0.1", peer_ep.port),
                      VehicleCodec(1, 1, "submarine"), fixed_peer=("127.0.0.1", peer_ep.port))
        good, other = mav.MAVLink(None, 1, 191), mav.MAVLink(None, 1, 42)
        sp = (123, 1, 1, 8, 1511, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.1)
        v1 = mav.MAVLink(None, 1, 191)
        v1.WIRE_PROTOCOL_VERSION = "1.0"
        frames = [other.set_position_target_local_ned_encode(*sp).pack(other),          # wrong comp
                  good.heartbeat_encode(18, 8, 0, 0, 4).pack(good)
                  + other.set_position_target_local_ned_encode(*sp).pack(other),        # 2 frames
                  other.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(other),
                  b"\xfe\x09" + bytes(15)]                                                # v1 junk
        for f in frames:
            peer_ep.send_to(f, link.endpoint.local_address)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.sendto(good.set_position_target_local_ned_encode(*sp).pack(good),
                        link.endpoint.local_address)
        stranger.close()
        got, msgs, deadline = [], [], time.monotonic() + 5
        while sum(link.drops.values()) < 5 and time.monotonic() < deadline:
            s, m = link.receive(0.1)
            got += s
            msgs += m
        link.close()
    assert got == [] and msgs == []
    assert link.drops == {"wrong_component": 2, "not_one_mavlink2_frame": 2, "wrong_address": 1}

"""The mission as ArduPilot serves it: item 0 home, waypoints in the relative-altitude
frames (MAVSDK's mission API reads only those), uploads in the absolute or relative
global frames; hostile items refused and the old mission kept."""
from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mav

from comms.mavlink_vehicle import VehicleCodec, parse_request
from runtime.config import load_scenario
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.server import VehicleServer

from conftest import PAPER

GCS = (255, 190)
HOME = (386936000, -92080000, 5.0)          # lat_e7, lon_e7, AMSL alt [m] of the surface
REL, REL_LEGACY = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT


def _server():
    fc = flight_controller(load_scenario(PAPER / "strategy2-event.toml"), 1)
    codecs = {n: VehicleCodec(1, 1, "submarine") for n in ("companion", "gcs")}
    server = VehicleServer(fc, codecs, {n: StreamRates({}) for n in codecs}, wall=time.monotonic)
    server.home_global = lambda: HOME
    return server


def _ask(server, encode, link="gcs"):
    m = mav.MAVLink(None, *GCS)
    server.handle(link, parse_request(mav.MAVLink(None).parse_char(encode(m).pack(m))), GCS, 0.0)
    rx = mav.MAVLink(None)
    return [rx.parse_char(p) for p in server.take(link)]


def _upload(server, items):
    """items: (frame, command, x, y, z); returns the messages the vehicle answered."""
    out = _ask(server, lambda m: m.mission_count_encode(1, 1, len(items), 0))
    for seq, (frame, command, x, y, z) in enumerate(items):
        out += _ask(server, lambda m, s=seq, f=frame, c=command, x=x, y=y, z=z:
                    m.mission_item_int_encode(1, 1, s, f, c, 0, 1, 0, 0, 0, 0, x, y, z, 0))
    return out


def _download(server, legacy=False):
    count, = _ask(server, lambda m: m.mission_request_list_encode(1, 1, 0))
    items = []
    for seq in range(count.count):
        items += _ask(server, (lambda m, s=seq: m.mission_request_encode(1, 1, s, 0)) if legacy
                      else (lambda m, s=seq: m.mission_request_int_encode(1, 1, s, 0)))
    return items


WP = mav.MAV_CMD_NAV_WAYPOINT


def test_item_0_is_home_and_waypoints_come_back_relative_to_it():
    server = _server()
    assert [(m.seq, m.frame, m.x, m.y, m.z) for m in _download(server)] == \
        [(0, REL, HOME[0], HOME[1], 0.0)]                 # no mission: home alone
    out = _upload(server, [(mav.MAV_FRAME_GLOBAL_INT, WP, 1, 2, 3.0),          # home's slot
                           (mav.MAV_FRAME_GLOBAL_INT, WP, 386940000, -92080000, 5.0),  # AMSL
                           (REL, WP, 386950000, -92070000, 2.5),
                           (mav.MAV_FRAME_GLOBAL, WP, 386960000, -92060000, 7.0),
                           (REL_LEGACY, WP, 386970000, -92050000, -3.0)])
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [mav.MAV_MISSION_ACCEPTED]
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Mission: home and 4 waypoints stored"
               for m in out)
    items = _download(server)
    assert [(m.seq, m.frame, m.command, m.x, m.y, m.z) for m in items] == [
        (0, REL, WP, HOME[0], HOME[1], 0.0), (1, REL, WP, 386940000, -92080000, 0.0),
        (2, REL, WP, 386950000, -92070000, 2.5), (3, REL, WP, 386960000, -92060000, 2.0),
        (4, REL, WP, 386970000, -92050000, -3.0)]
    legacy = _download(server, legacy=True)
    assert [(m.get_type(), m.frame) for m in legacy] == [("MISSION_ITEM", REL_LEGACY)] * 5
    assert legacy[2].x == pytest.approx(38.695, abs=1e-5)   # float32 degrees and legacy[2].z == 2.5
    ack, = _ask(server, lambda m: m.mission_request_int_encode(1, 1, 5, 0))
    assert ack.get_type() == "MISSION_ACK" and ack.type == mav.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.parametrize("item, result, text", [
    ((mav.MAV_FRAME_LOCAL_NED, WP, 1, 2, 0.0), mav.MAV_MISSION_UNSUPPORTED, "global frame"),
    ((mav.MAV_FRAME_MISSION, WP, 1, 2, 0.0), mav.MAV_MISSION_UNSUPPORTED, "global frame"),
    ((REL, mav.MAV_CMD_DO_JUMP, 1, 2, 0.0), mav.MAV_MISSION_UNSUPPORTED, "global frame"),
    ((REL, WP, 1, 2, float("nan")), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((REL, WP, 1, 2, float("inf")), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((REL, WP, 1, 2, 1e9), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((mav.MAV_FRAME_GLOBAL_INT, WP, 1, 2, -3e38), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((REL, WP, 900_000_001, 2, 0.0), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((REL, WP, 1, -2**31, 0.0), mav.MAV_MISSION_ERROR, "item 1 out of range"),
    ((255, WP, 1, 2, 0.0), mav.MAV_MISSION_UNSUPPORTED, "global frame"),
])
def test_a_hostile_item_refuses_the_upload_and_keeps_the_old_mission(item, result, text):
    server = _server()
    _upload(server, [(REL, WP, 0, 0, 0.0), (REL, WP, 386940000, -92080000, 1.0)])
    before = list(server.mission.items)
    out = _upload(server, [(REL, WP, 0, 0, 0.0), item, (REL, WP, 3, 4, 0.0)])
    acks = [m for m in out if m.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [result]
    assert any(text in m.text for m in out if m.get_type() == "STATUSTEXT")
    assert server.mission.items == before and not server.mission.uploading("gcs")


def test_the_companions_upload_is_home_then_its_lane():
    """The companion's mission (autopilot/companion.py) is what the vehicle serves back:
    home, then its lane, every 10 m, at the surface."""
    from types import SimpleNamespace
    from autopilot.companion import lane_waypoints
    lane = SimpleNamespace(point_and_derivative=lambda g: (g, 0.0, 1.0, 0.0))   # due north
    mission = lane_waypoints(lane, 30.0, (38.6936, -9.2080, 5.0))
    assert len(mission) == 5 and mission[0] == (386936000, -92080000, 5.0)
    server = _server()
    codec = VehicleCodec(1, 191, "submarine")
    out = _ask(server, lambda m: m.mission_count_encode(1, 1, len(mission), 0), link="companion")
    for seq, item in enumerate(mission):
        packet = codec.mission_item(seq, len(mission), *item, target=(1, 1))   # frame 5, AMSL
        server.handle("companion", parse_request(mav.MAVLink(None).parse_char(packet)), (1, 191), 0.0)
    items = _download(server)
    assert [m.z for m in items] == [0.0] * 5 and [m.frame for m in items] == [REL] * 5
    assert [m.x for m in items[1:]] == [item[0] for item in mission[1:]]
    assert out[0].get_type() == "MISSION_REQUEST_INT"

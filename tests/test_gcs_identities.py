"""Ground stations of any common system id are served from the configured GCS address
(``mavlink.gcs_system_ids``: 255 and MAVSDK's 245 among the defaults), never their
setpoints; another id is told once that it is not served. The key is checked at load,
its errors naming key and value."""
from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mav

from comms.mavlink_udp import UdpEndpoint
from comms.mavlink_vehicle import VehicleCodec
from runtime.config import load_scenario
from runtime.config_vehicle import GCS_SYSTEM_IDS
from runtime.errors import ConfigError
from sil.vehicle.links import FcLink

from conftest import PAPER

SCENARIO = PAPER / "strategy2-event.toml"


def test_the_default_serves_the_common_ground_station_ids_but_no_vehicle_id():
    scn = load_scenario(SCENARIO).scenario
    assert {255, 245} <= scn.gcs_systems() == frozenset(GCS_SYSTEM_IDS)
    scn = load_scenario(SCENARIO, ["vehicles.0.id=245", "topology.edges=[[245, 2], [2, 3]]"]).scenario
    assert 245 not in scn.gcs_systems() and 255 in scn.gcs_systems()
    scn = load_scenario(SCENARIO, ["mavlink.gcs_system_ids=[200]"]).scenario
    assert scn.gcs_systems() == {200}


@pytest.mark.parametrize("value, words", [
    ("[]", "a list of 1 to 16"),
    ("255", "a list of 1 to 16"),
    ('"255"', "a list of 1 to 16"),
    ("[0]", "0 is not a MAVLink system id"),
    ("[256]", "256 is not a MAVLink system id"),
    ("[-1, 255]", "-1 is not a MAVLink system id"),
    ("[255.5]", "255.5 is not a MAVLink system id"),
    ("[true]", "True is not a MAVLink system id"),
    ('["x"]', "'x' is not a MAVLink system id"),
    ("[255, 255]", "listed twice"),
    (str(list(range(1, 18))), "a list of 1 to 16"),
    ("[255, 2]", "[2] are vehicle ids"),
])
def test_bad_gcs_ids_are_refused_at_load_naming_key_and_value(value, words):
    with pytest.raises(ConfigError) as exc:
        load_scenario(SCENARIO, [f"mavlink.gcs_system_ids={value}"])
    assert "mavlink.gcs_system_ids" in str(exc.value) and words in str(exc.value)


def _gcs_link(peer_port: int, systems=frozenset(GCS_SYSTEM_IDS)):
    return FcLink("gcs", 1, UdpEndpoint("127.0.0.1", 0, "127.0.0.1", peer_port),
                  VehicleCodec(1, 1, "submarine"), fixed_peer=("127.0.0.1", peer_port),
                  gcs_systems=systems)


def _receive(link, until, timeout_s=5.0):
    got, msgs, deadline = [], [], time.monotonic() + timeout_s
    while not until(got, msgs) and time.monotonic() < deadline:
        s, m = link.receive(0.05)
        got += s
        msgs += m
    return got, msgs


@pytest.mark.parametrize("sysid", [255, 245, 250])
def test_a_ground_station_of_a_served_id_is_heard_its_setpoints_never(sysid):
    with UdpEndpoint("127.0.0.1", 0) as gcs:
        link = _gcs_link(gcs.port)
        m = mav.MAVLink(None, sysid, 190)
        sp = (0, 1, 1, 8, 1511, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.1)
        gcs.send_to(m.param_request_read_encode(1, 1, b"FS_ACTION", -1).pack(m), link.endpoint.local_address)
        gcs.send_to(m.set_position_target_local_ned_encode(*sp).pack(m), link.endpoint.local_address)
        got, msgs = _receive(link, lambda g, ms: ms and link.drops)
        link.close()
    assert got == [] and [x.get_type() for x in msgs] == ["PARAM_REQUEST_READ"]
    assert msgs[0].get_srcSystem() == sysid
    assert link.drops == {"setpoint_from_non_companion": 1} and link.strangers == set()


def test_another_id_is_dropped_and_told_once_even_under_a_flood():
    with UdpEndpoint("127.0.0.1", 0) as gcs:
        link = _gcs_link(gcs.port, frozenset({255}))
        msgs = []
        ids = list(range(1, 256)) * 2                 # every id twice, 255 among them
        for start in range(0, len(ids), 30):          # in bursts the socket buffer holds
            for sysid in ids[start:start + 30]:
                m = mav.MAVLink(None, sysid, 190)
                gcs.send_to(m.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m),
                            link.endpoint.local_address)
            msgs += _receive(link, lambda g, ms, n=min(start + 30, len(ids)): link.frames >= n)[1]
        texts, rx, deadline = [], mav.MAVLink(None), time.monotonic() + 2
        while time.monotonic() < deadline and len(texts) < 16:
            for data in gcs.recv(0.1):
                msg = rx.parse_char(data)
                if msg is not None and msg.get_type() == "STATUSTEXT":
                    texts.append(msg.text)
        link.close()
    assert [x.get_srcSystem() for x in msgs] == [255, 255]
    assert link.receiver.counters["wrong_system"] == 508
    assert len(link.strangers) == 16 and len(texts) == 16       # bounded: 16 ids told, once each
    assert texts[0] == "GCS system 1 not served (mavlink.gcs_system_ids)"

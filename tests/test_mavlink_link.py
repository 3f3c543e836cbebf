"""MAVLink adapter: codec round trips, quantization, receiver robustness, UDP, tlog."""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from comms.mavlink_codec import (
    AUTOPILOT_COMPONENT,
    MAV_TYPE_SUBMARINE,
    MAV_TYPE_SURFACE_BOAT,
    PLANT_COMPONENT,
    MavlinkCodec,
    local_from_global,
    quantize_measurement,
    quantize_setpoint,
    wrap_pi,
)
from comms.mavlink_receiver import MavlinkReceiver
from comms.mavlink_udp import PortInUseError, TlogWriter, UdpEndpoint
from runtime.signals import Measurement, Setpoint

VID = 3
EPOCH_US = 1_767_225_600 * 1_000_000  # a fixed tlog epoch, as the scenario config gives
REPO = Path(__file__).resolve().parents[1]


def f32(v: float) -> float:
    return float(np.float32(v))


def angdiff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def one(rx: MavlinkReceiver, packet: bytes):
    msgs = rx.feed(packet)
    assert len(msgs) == 1, rx.counters
    return msgs[0]


# ---- round trips -----------------------------------------------------------------

def test_setpoint_round_trip_and_header():
    ap = MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    sp = Setpoint(12_345_678, 0.4321, -0.0123)
    pkt = ap.encode_setpoint(sp, target_system=VID)
    assert pkt[0] == 0xFD  # MAVLink 2
    msg = one(rx, pkt)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (VID, AUTOPILOT_COMPONENT)
    assert (msg.target_system, msg.target_component) == (VID, PLANT_COMPONENT)
    assert msg.type_mask == 1511
    assert msg.coordinate_frame == 8  # MAV_FRAME_BODY_NED
    assert msg.vy == 0.0 and msg.time_boot_ms == 12_345
    got = rx.to_signal(msg)
    assert got == Setpoint(12_345_000, f32(0.4321), f32(-0.0123))
    # pymavlink advances the sequence number per packet
    assert ap.encode_setpoint(sp, VID)[4] == (pkt[4] + 1) % 256


@pytest.mark.parametrize("heading", [0.0, 0.3, -2.0, math.pi, -math.pi, math.pi - 1e-9,
                                     -math.pi + 1e-9, math.pi / 2, 7.0, -7.0, 100.0])
def test_measurement_round_trip(heading):
    plant = MavlinkCodec(VID, PLANT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    m = Measurement(987_654_321, 123.456, -78.9, heading, 0.51, -0.033)
    pkt = plant.encode_measurement(m)
    assert pkt[0] == 0xFD
    msg = one(rx, pkt)
    assert msg.get_type() == "ODOMETRY"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (VID, PLANT_COMPONENT)
    assert (msg.frame_id, msg.child_frame_id) == (1, 12)  # LOCAL_NED, BODY_FRD
    assert math.isnan(msg.vy)  # sway is not measured
    assert math.isnan(msg.pose_covariance[0]) and math.isnan(msg.velocity_covariance[0])
    assert msg.z == 0.0 and msg.vz == 0.0 and msg.time_usec == m.t_us
    got = rx.to_signal(msg)
    assert got.t_us == m.t_us
    assert (got.x_m, got.y_m, got.surge_mps, got.yaw_rate_rps) == (
        f32(m.x_m), f32(m.y_m), f32(m.surge_mps), f32(m.yaw_rate_rps))
    assert -math.pi < got.heading_rad <= math.pi
    assert angdiff(got.heading_rad, heading) < 1e-6


def test_quantize_equals_encode_decode_on_random_inputs():
    rng = np.random.default_rng(20240611)
    plant = MavlinkCodec(VID, PLANT_COMPONENT)
    ap = MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    n = 3000
    t = rng.integers(0, 10**10, n)
    pos = rng.uniform(-3000.0, 3000.0, (n, 2))
    heading = np.concatenate([rng.uniform(-10.0, 10.0, n - 6),
                              [math.pi, -math.pi, 0.0, 2 * math.pi, -3 * math.pi, 1e-12]])
    vel = rng.normal(0.0, 1.0, (n, 2))
    for i in range(n):
        # numpy scalars on purpose: the plant may hand them over
        m = Measurement(t[i], pos[i, 0], pos[i, 1], heading[i], vel[i, 0], vel[i, 1])
        q = quantize_measurement(m)
        assert q == rx.feed_signals(plant.encode_measurement(m))[0]
        assert all(type(v) is float for v in q[1:]) and type(q.t_us) is int
        sp = Setpoint(int(t[i]), float(vel[i, 0]), float(vel[i, 1]))
        assert quantize_setpoint(sp) == rx.feed_signals(ap.encode_setpoint(sp, VID))[0]
    assert rx.counters["bad_data"] == 0 and rx.counters["unsupported"] == 0


# ---- telemetry ---------------------------------------------------------------------

@pytest.mark.parametrize("origin", [(38.7, -9.1), (0.0, 0.0), (-60.5, 179.995), (71.0, -179.999)])
def test_global_position_round_trip(origin):
    lat0, lon0 = origin
    rng = np.random.default_rng(7)
    codec = MavlinkCodec(VID, PLANT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    for _ in range(300):
        r, a = 1000.0 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        x, y, hdg = r * math.cos(a), r * math.sin(a), rng.uniform(-10.0, 10.0)
        msg = one(rx, codec.encode_global_position(5_000_000, x, y, hdg, 0.5, -1.25, lat0, lon0, 0.0))
        assert -180e7 <= msg.lon <= 180e7
        x2, y2 = local_from_global(msg.lat, msg.lon, lat0, lon0)
        assert math.hypot(x2 - x, y2 - y) < 0.01
        assert 0 <= msg.hdg <= 35999
        assert abs(math.radians(msg.hdg / 100.0) - hdg % (2 * math.pi)) < 1e-3 or msg.hdg == 0
        assert (msg.vx, msg.vy, msg.vz, msg.alt, msg.relative_alt) == (50, -125, 0, 0, 0)
        assert msg.time_boot_ms == 5000
    msg = one(rx, codec.encode_global_position(0, 0, 0, -1e-9, 0, 0, lat0, lon0, 12.0, depth_m=2.5))
    assert (msg.alt, msg.relative_alt, msg.hdg) == (9500, -2500, 0)


def test_attitude_named_float_heartbeat():
    plant = MavlinkCodec(VID, PLANT_COMPONENT)
    ap = MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    att = one(rx, plant.encode_attitude(2_500_000, 7.0, 0.25))
    assert att.time_boot_ms == 2500 and att.roll == 0.0 and att.pitch == 0.0
    assert abs(att.yaw - wrap_pi(7.0)) < 1e-6 and att.yawspeed == 0.25
    assert wrap_pi(-math.pi) == math.pi and wrap_pi(3 * math.pi) == math.pi
    nv = one(rx, ap.encode_named_float(1_000_000, "gamma", 12.5))
    assert (nv.name, nv.value, nv.time_boot_ms) == ("gamma", 12.5, 1000)
    assert one(rx, ap.encode_named_float(0, "x" * 10, 1.0)).name == "x" * 10
    for bad in ("x" * 11, "", "γ", "a\x00b"):
        with pytest.raises(ValueError):
            ap.encode_named_float(0, bad, 1.0)
    hb = one(rx, plant.encode_heartbeat(MAV_TYPE_SUBMARINE, is_plant=True))
    assert (hb.type, hb.autopilot, hb.system_status) == (MAV_TYPE_SUBMARINE, 0, 4)  # GENERIC, ACTIVE
    assert hb.base_mode == 1 | 8 | 128  # custom mode, guided, armed
    assert one(rx, plant.encode_heartbeat("surface_boat", True)).type == MAV_TYPE_SURFACE_BOAT
    hb = one(rx, ap.encode_heartbeat(MAV_TYPE_SUBMARINE, is_plant=False))
    assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (18, 8, AUTOPILOT_COMPONENT)
    with pytest.raises(ValueError):
        ap.encode_heartbeat("zeppelin", True)


# ---- receiver robustness -----------------------------------------------------------

def test_receiver_counts_bad_input_and_recovers():
    plant = MavlinkCodec(VID, PLANT_COMPONENT)
    other = MavlinkCodec(VID + 1, PLANT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    m = Measurement(1_000_000, 1.0, 2.0, 0.5, 0.5, 0.0)
    good = plant.encode_measurement(m)
    flipped = bytearray(good)
    flipped[-1] ^= 0xFF
    junk = [b"", b"hello, not mavlink", bytes([0xFD, 200, 0, 0, 7]), bytes(range(256)) * 3]
    for d in junk:
        assert rx.feed(d) == []
    n_junk = rx.counters["bad_data"]
    assert n_junk >= 3
    assert rx.feed(good[:-5]) == []                           # truncated
    assert rx.feed(bytes(flipped)) == []                      # CRC
    assert rx.feed(other.encode_measurement(m)) == []         # another vehicle
    assert rx.counters["bad_data"] == n_junk + 2
    assert rx.counters["wrong_system"] == 1
    assert rx.feed_signals(good) == [quantize_measurement(m)]
    # junk in front of a packet in the same datagram: the packet survives
    assert rx.feed_signals(b"\x00\x01\x02junk" + good) == [quantize_measurement(m)]
    # fuzz: random datagrams and mutated packets never raise, and the link recovers
    rng = np.random.default_rng(1)
    for _ in range(300):
        rx.feed(rng.bytes(int(rng.integers(1, 300))))
        mutated = bytearray(good)
        mutated[int(rng.integers(0, len(good)))] ^= int(rng.integers(1, 256))
        rx.feed(bytes(mutated))
    assert rx.feed_signals(good) == [quantize_measurement(m)]


def test_receiver_ignores_unused_and_unsupported_messages():
    ap = MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    gcs_same = MavlinkCodec(VID, 190).mav  # raw pymavlink encoders for foreign traffic
    gcs_255 = MavlinkCodec(255, 190).mav
    cmd = gcs_same.command_long_encode(VID, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)
    ftp = gcs_same.file_transfer_protocol_encode(0, VID, 1, [0] * 251)
    for msg in (cmd, ftp):
        assert rx.feed_signals(msg.pack(gcs_same)) == []
        assert rx.feed_signals(msg.pack(gcs_255)) == []
    assert rx.counters["ignored"] == 2 and rx.counters["wrong_system"] == 2
    assert rx.ignored_types == {"COMMAND_LONG": 1, "FILE_TRANSFER_PROTOCOL": 1}
    assert rx.feed_signals(ap.encode_heartbeat(MAV_TYPE_SUBMARINE, False)) == []
    assert rx.counters["heartbeat"] == 1 and rx.last_heartbeat.type == 18
    assert rx.feed_signals(ap.encode_setpoint(Setpoint(0, 1.0, 0.0), target_system=VID + 1)) == []
    assert rx.counters["wrong_target"] == 1
    local = gcs_same.set_position_target_local_ned_encode(0, VID, 1, 1, 1511, *[0.0] * 11)
    position = gcs_same.set_position_target_local_ned_encode(0, VID, 1, 8, 3580, *[0.0] * 11)
    nan_sp = ap.encode_setpoint(Setpoint(0, float("nan"), 0.0), VID)
    odo_ned = gcs_same.odometry_encode(0, 1, 1, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                       [0.0] * 21, [0.0] * 21)
    for pkt in (local.pack(gcs_same), position.pack(gcs_same), nan_sp, odo_ned.pack(gcs_same)):
        assert rx.feed_signals(pkt) == []
    assert rx.counters["unsupported"] == 4
    sp_1527 = gcs_same.set_position_target_local_ned_encode(
        2000, VID, 0, 9, 1527, 0, 0, 0, 0.75, 0, 0, 0, 0, 0, 0, 0.5)
    assert rx.feed_signals(sp_1527.pack(gcs_same)) == [Setpoint(2_000_000, 0.75, 0.5)]


# ---- UDP -----------------------------------------------------------------------------

def test_udp_exchange_setpoint_and_measurement(tmp_path):
    plant_codec = MavlinkCodec(VID, PLANT_COMPONENT)
    ap_codec = MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    sim_t = [0]
    with TlogWriter(tmp_path / "tap.tlog", EPOCH_US) as tap, \
            UdpEndpoint("127.0.0.1", 0) as plant, \
            UdpEndpoint("127.0.0.1", 0, "127.0.0.1", plant.port, tap=tap,
                        tap_clock=lambda: sim_t[0]) as ap:
        plant.set_peer("127.0.0.1", ap.port)
        plant_rx, ap_rx = MavlinkReceiver(VID), MavlinkReceiver(VID)
        m = Measurement(100_000, 5.0, -3.0, 1.0, 0.5, 0.02)
        plant.send(plant_codec.encode_measurement(m))
        sim_t[0] = 100_000
        got = [s for d in ap.recv(2.0) for s in ap_rx.feed_signals(d)]
        assert got == [quantize_measurement(m)]
        sp = Setpoint(100_000, 0.6, -0.01)
        sim_t[0] = 150_000
        ap.send(ap_codec.encode_setpoint(sp, VID))
        got = [s for d in plant.recv(2.0) for s in plant_rx.feed_signals(d)]
        assert got == [quantize_setpoint(sp)]
        # recv drains everything already queued in one call
        for _ in range(5):
            plant.send(plant_codec.encode_heartbeat(MAV_TYPE_SUBMARINE, True))
        sim_t[0] = 200_000
        deadline, n = time.monotonic() + 2.0, 0
        while n < 5 and time.monotonic() < deadline:
            n += len(ap.recv(0.5))
        assert n == 5
        # an empty wait is bounded
        t0 = time.monotonic()
        assert ap.recv(0.05) == []
        assert 0.04 <= time.monotonic() - t0 < 1.0
        assert ap.recv(0) == []
    assert ap.closed and plant.closed and tap.closed
    rows = read_tlog_with_mavutil(tmp_path / "tap.tlog")
    assert [r[0] for r in rows] == ["ODOMETRY", "SET_POSITION_TARGET_LOCAL_NED"] + ["HEARTBEAT"] * 5
    assert [r[1] for r in rows[:2]] == [EPOCH_US + 100_000, EPOCH_US + 150_000]


def test_udp_learns_peer_when_none_given():
    with UdpEndpoint("127.0.0.1", 0) as gcs_side, \
            UdpEndpoint("127.0.0.1", 0, "127.0.0.1", gcs_side.port) as gcs:
        gcs_side.send(b"dropped")
        assert gcs_side.counters["no_peer"] == 1
        gcs.send(b"hello")
        assert gcs_side.recv(2.0) == [b"hello"]
        gcs_side.send(b"reply")
        assert gcs.recv(2.0) == [b"reply"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL, SO_MEMINFO")
@pytest.mark.parametrize("read", ["ancillary", "socket"])
def test_udp_counts_the_datagrams_the_kernel_drops(read):
    """A receive buffer overrun: every datagram sent is either received or in
    ``kernel_drops``, from a later datagram's ancillary data or from the socket itself
    (the only way to see drops after the last datagram received)."""
    with UdpEndpoint("127.0.0.1", 0) as rx, UdpEndpoint("127.0.0.1", 0, "127.0.0.1", rx.port) as tx:
        rx._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)   # a few dozen
        n = 500
        for _ in range(n):
            tx.send(b"x" * 40)
        got = len(rx.recv(1.0))
        assert 0 < got < n and "kernel_drops" not in rx.counters   # queued before any drop
        if read == "ancillary":
            tx.send(b"after")
            assert rx.recv(1.0) == [b"after"]
            got += 1
            n += 1
            assert rx.counters["kernel_drops"] == n - got
        assert rx.stats()["kernel_drops"] == n - got
        assert rx.stats()["received"] == got


@pytest.mark.parametrize("owner_reuseaddr", [False, True])
def test_udp_port_in_use_fails_loudly_and_steals_nothing(owner_reuseaddr):
    owner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if owner_reuseaddr:  # what mavutil's udpin does
        owner.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    owner.bind(("127.0.0.1", 0))
    owner.settimeout(2.0)
    port = owner.getsockname()[1]
    try:
        with pytest.raises(PortInUseError, match=str(port)) as info:
            UdpEndpoint("127.0.0.1", port)
        assert isinstance(info.value, OSError)
        with UdpEndpoint("127.0.0.1", 0, "127.0.0.1", port) as sender:
            sender.send(b"for the owner")
        assert owner.recvfrom(100)[0] == b"for the owner"
    finally:
        owner.close()


# ---- tlog -----------------------------------------------------------------------------

_READER = textwrap.dedent("""
    import json, sys
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(sys.argv[1], dialect="common")
    rows = []
    while True:
        m = log.recv_msg()
        if m is None:
            break
        rows.append([m.get_type(), round(m._timestamp * 1e6), m.get_srcSystem(),
                     m.get_srcComponent(), m.get_seq()])
    print(json.dumps(rows))
""")


def read_tlog_with_mavutil(path) -> list:
    """Read a tlog with pymavlink's own reader in a subprocess (mavutil's globals stay there)."""
    env = dict(os.environ, MAVLINK20="1", MAVLINK_DIALECT="common")
    out = subprocess.run([sys.executable, "-c", _READER, str(path)], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=30, check=True)
    return json.loads(out.stdout)


def _tlog_packets():
    plant, ap = MavlinkCodec(VID, PLANT_COMPONENT), MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    return [
        (0, plant.encode_heartbeat(MAV_TYPE_SUBMARINE, True)),
        (0, ap.encode_heartbeat(MAV_TYPE_SUBMARINE, False)),
        (20_000, plant.encode_measurement(Measurement(20_000, 1.0, 2.0, 0.1, 0.5, 0.0))),
        (20_000, ap.encode_setpoint(Setpoint(20_000, 0.5, 0.01), VID)),
        (40_000, plant.encode_global_position(40_000, 1.0, 2.0, 0.1, 0.5, 0.0, 38.7, -9.1, 0.0)),
        (40_000, ap.encode_named_float(40_000, "gamma", 3.25)),
        (1_000_000, plant.encode_attitude(1_000_000, 0.1, 0.0)),
    ]


def test_tlog_readable_by_pymavlink(tmp_path):
    path = tmp_path / "link.tlog"
    packets = _tlog_packets()
    with TlogWriter(path, epoch_us=EPOCH_US) as log:
        for t, pkt in packets:
            log.write(t, pkt)
    assert log.records == len(packets)
    assert path.stat().st_size == sum(8 + len(p) for _, p in packets)
    rows = read_tlog_with_mavutil(path)
    assert [r[0] for r in rows] == ["HEARTBEAT", "HEARTBEAT", "ODOMETRY",
                                    "SET_POSITION_TARGET_LOCAL_NED", "GLOBAL_POSITION_INT",
                                    "NAMED_VALUE_FLOAT", "ATTITUDE"]
    assert [r[1] for r in rows] == [EPOCH_US + t for t, _ in packets]
    comps = [PLANT_COMPONENT, AUTOPILOT_COMPONENT] * 3 + [PLANT_COMPONENT]
    assert [(r[2], r[3]) for r in rows] == [(VID, c) for c in comps]
    assert [r[4] for r in rows] == [0, 0, 1, 1, 2, 2, 3]
    with pytest.raises(ValueError):
        TlogWriter(tmp_path / "x.tlog").write(-1, b"")


_WRITER = textwrap.dedent("""
    import sys, time
    from tests.test_mavlink_link import _tlog_packets
    from comms.mavlink_udp import TlogWriter
    log = TlogWriter(sys.argv[1], epoch_us=int(sys.argv[2]))
    for t, pkt in _tlog_packets():
        log.write(t, pkt)
    log.close()
    print("closed", flush=True)
    time.sleep(30)
""")


def test_tlog_survives_sigterm_after_close(tmp_path):
    path = tmp_path / "killed.tlog"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), str(EPOCH_US)],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "closed"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == -signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        proc.stdout.close()
    expected = b"".join(struct.pack(">Q", EPOCH_US + t) + p for t, p in _tlog_packets())
    assert path.read_bytes() == expected

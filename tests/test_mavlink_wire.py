"""The per-tick pair's fast framing (comms/mavlink_wire.py) against pymavlink itself:
the same bytes out, the same signals and counters in, pymavlink's handling of
everything else."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from comms import mavlink_codec as codec_mod
from comms import mavlink_layouts as layouts_mod
from comms import mavlink_receiver as receiver_mod
from comms.mavlink_codec import (
    AUTOPILOT_COMPONENT,
    PLANT_COMPONENT,
    MavlinkCodec,
)
from comms.mavlink_receiver import MavlinkReceiver
from comms.mavlink_wire import Layout, crc_mcrf4xx, frame_msg_id
from runtime.signals import Measurement, Setpoint

VID = 4


class Sink:
    last = b""

    def write(self, buf: bytes) -> None:
        self.last = buf


class Reference:
    """pymavlink's own MAVLink.send of the codec's messages (the bytes to match)."""

    def __init__(self, system_id: int, component_id: int):
        self.sink = Sink()
        self.mav = mav.MAVLink(self.sink, system_id, component_id)

    def send(self, msg) -> bytes:
        self.mav.send(msg)
        return self.sink.last

    def setpoint(self, sp: Setpoint, target: int) -> bytes:
        return self.send(mav.MAVLink_set_position_target_local_ned_message(
            sp.t_us // 1000, target, PLANT_COMPONENT, 8, 1511, 0.0, 0.0, 0.0,
            sp.surge_mps, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, sp.yaw_rate_rps))

    def odometry(self, m: Measurement) -> bytes:
        half = 0.5 * codec_mod.wrap_pi(m.heading_rad)
        cov = [float("nan")] + [0.0] * 20
        return self.send(mav.MAVLink_odometry_message(
            m.t_us, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, m.x_m, m.y_m, 0.0,
            [math.cos(half), 0.0, 0.0, math.sin(half)], m.surge_mps, float("nan"), 0.0,
            0.0, 0.0, m.yaw_rate_rps, cov, cov, 0, mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0))

    def heartbeat(self, is_plant: bool) -> bytes:
        if is_plant:
            return self.send(self.mav.heartbeat_encode(
                mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_GENERIC, 1 | 8 | 128, 0, mav.MAV_STATE_ACTIVE))
        return self.send(self.mav.heartbeat_encode(
            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE))


def random_measurement(rng) -> Measurement:
    return Measurement(int(rng.integers(0, 2**40)), float(rng.normal(0, 300)),
                       float(rng.normal(0, 300)), float(rng.uniform(-7, 7)),
                       float(rng.normal(1, 0.5)), float(rng.normal(0, 0.2)))


def random_setpoint(rng) -> Setpoint:
    return Setpoint(int(rng.integers(0, 2**31)) * 1000 + int(rng.integers(0, 1000)),
                    float(rng.normal(1, 0.5)), float(rng.normal(0, 0.2)))


def test_crc_is_pymavlinks_x25():
    rng = np.random.default_rng(3)
    for _ in range(300):
        data = rng.bytes(int(rng.integers(0, 300)))
        start = int(rng.integers(0, 2**16))
        ref = mav.x25crc()
        ref.crc = start
        ref.accumulate(data)
        assert crc_mcrf4xx(data, start) == ref.crc
    assert crc_mcrf4xx(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


def test_layouts_match_pymavlink():
    for cls in (mav.MAVLink_odometry_message, mav.MAVLink_set_position_target_local_ned_message):
        layout = Layout(cls.id, cls.crc_extra, cls.unpacker.format)
        assert (layout.msg_id, layout.size) == (cls.id, cls.unpacker.size)


def test_encoders_send_the_bytes_pymavlink_sends():
    rng = np.random.default_rng(7)
    for comp in (PLANT_COMPONENT, AUTOPILOT_COMPONENT):
        fast, ref = MavlinkCodec(VID, comp), Reference(VID, comp)
        for i in range(600):  # past two sequence wraparounds, every message type
            m, sp = random_measurement(rng), random_setpoint(rng)
            if i % 50 == 0:  # zeros everywhere: payload cut down to its last non-zero byte
                m, sp = Measurement(0, 0.0, 0.0, 0.0, 0.0, 0.0), Setpoint(0, 0.0, 0.0)
            assert fast.encode_measurement(m) == ref.odometry(m)
            assert fast.encode_setpoint(sp, VID) == ref.setpoint(sp, VID)
            if i % 7 == 0:
                assert fast.encode_heartbeat("submarine", True) == ref.heartbeat(True)
                assert fast.encode_heartbeat("submarine", False) == ref.heartbeat(False)
            if i % 5 == 0:
                ms, value = m.t_us // 1000 % 2**32, float(rng.normal(0, 100))
                t_us = ms * 1000
                assert fast.encode_named_float(t_us, "gamma", value) == ref.send(
                    ref.mav.named_value_float_encode(ms, b"gamma", value))
                assert fast.encode_attitude(t_us, m.heading_rad, m.yaw_rate_rps) == ref.send(
                    ref.mav.attitude_encode(ms, 0.0, 0.0, codec_mod.wrap_pi(m.heading_rad),
                                            0.0, 0.0, m.yaw_rate_rps))
                gpi = fast.encode_global_position(t_us, m.x_m, m.y_m, m.heading_rad, 0.5, -0.25,
                                                  38.7, -9.1, 0.0)
                want = receiver_mod.MavlinkReceiver().feed(gpi)[0]   # fields via pymavlink's parser
                assert gpi == ref.send(ref.mav.global_position_int_encode(
                    ms, want.lat, want.lon, want.alt, want.relative_alt, 50, -25, 0, want.hdg))
        assert fast.mav.seq == ref.mav.seq
        assert fast.mav.total_bytes_sent == ref.mav.total_bytes_sent
    with pytest.raises(ValueError):
        MavlinkCodec(VID, PLANT_COMPONENT).encode_measurement(Measurement(-1, 0, 0, 0, 0, 0))


def both(datagram: bytes, fast: MavlinkReceiver, slow: MavlinkReceiver):
    got = fast.feed_signals(datagram)
    want = slow.feed_signals(datagram)
    assert fast.last_heartbeat == slow.last_heartbeat
    assert got == want or (len(got) == len(want) and all(
        all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(g, w))
        for g, w in zip(got, want)))
    assert fast.counters == slow.counters
    return got


@pytest.mark.parametrize("wanted", [None, frozenset({"ODOMETRY", "HEARTBEAT"}),
                                    frozenset({"SET_POSITION_TARGET_LOCAL_NED"})])
def test_fast_receiver_equals_pymavlink_path(wanted):
    rng = np.random.default_rng(11)
    fast = MavlinkReceiver(expected_system=VID, wanted=wanted)
    slow = MavlinkReceiver(expected_system=VID, wanted=wanted, fast=False)
    plant, ap = MavlinkCodec(VID, PLANT_COMPONENT), MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    other = MavlinkCodec(VID + 1, PLANT_COMPONENT)
    gcs = MavlinkCodec(VID, 190).mav
    n_fast_signals = 0
    for _ in range(400):
        packets = [plant.encode_measurement(random_measurement(rng)),
                   ap.encode_setpoint(random_setpoint(rng), VID),
                   ap.encode_setpoint(random_setpoint(rng), VID + 1),        # wrong target
                   other.encode_measurement(random_measurement(rng)),         # wrong system
                   gcs.set_position_target_local_ned_encode(                  # unsupported mask
                       0, VID, 1, 8, 3580, *[0.0] * 11).pack(gcs),
                   gcs.odometry_encode(0, 1, 1, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                       [0.0] * 21, [0.0] * 21).pack(gcs),      # NED/NED frames
                   plant.encode_heartbeat("submarine", True),
                   ap.encode_heartbeat("submarine", False)]
        good = packets[0]
        mutated = bytearray(good)
        mutated[int(rng.integers(0, len(good)))] ^= int(rng.integers(1, 256))
        packets += [bytes(mutated), good[:-3], good + good, good + b"\x00", b"\xfd" + good[1:4]]
        for p in packets:
            n_fast_signals += len(both(p, fast, slow))
    assert n_fast_signals >= 400
    assert fast.counters["bad_data"] >= 400
    assert fast.counters["wrong_system"] + fast.counters["ignored"] >= 400  # header skip


def test_fast_path_leaves_odd_frames_to_pymavlink():
    plant = MavlinkCodec(VID, PLANT_COMPONENT)
    m = Measurement(5_000_000, 1.0, -2.0, 0.3, 0.9, 0.01)
    good = plant.encode_measurement(m)
    layout = layouts_mod._ODOMETRY
    assert frame_msg_id(good) == mav.MAVLINK_MSG_ID_ODOMETRY
    assert layout.unframe(good) is not None
    signed = bytes([good[0], good[1], 1]) + good[3:]
    for odd in (signed, good + b"\x00", good[:-1], good[:5], b"\xfe" + good[1:]):
        assert layout.unframe(odd) is None
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 1
    assert layout.unframe(bytes(bad_crc)) is None
    assert layouts_mod._SETPOINT.unframe(good) is None   # another message id


def test_per_tick_pair_never_reaches_pymavlinks_parser(monkeypatch):
    def boom(*_args, **_kw):
        raise AssertionError("pymavlink parser called")
    plant, ap = MavlinkCodec(VID, PLANT_COMPONENT), MavlinkCodec(VID, AUTOPILOT_COMPONENT)
    rx = MavlinkReceiver(expected_system=VID)
    monkeypatch.setattr(mav.MAVLink, "parse_char", boom)
    m, sp = Measurement(1_000, 1.0, 2.0, 0.1, 0.5, 0.0), Setpoint(2_000, 0.5, 0.1)
    assert rx.feed_signals(plant.encode_measurement(m)) == [codec_mod.quantize_measurement(m)]
    assert rx.feed_signals(ap.encode_setpoint(sp, VID)) == [codec_mod.quantize_setpoint(sp)]
    assert rx.feed_signals(plant.encode_heartbeat("surface_boat", True)) == []
    assert rx.last_heartbeat == receiver_mod.Heartbeat(11, 0, 1 | 8 | 128, 0, 4, VID, PLANT_COMPONENT)
    assert rx.counters["bad_data"] == 0 and rx.counters["heartbeat"] == 1

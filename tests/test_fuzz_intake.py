"""Fuzzing every intake with Hypothesis (sized for CI): the vehicle's
MAVLink intake, the autopilot's, the gamma codec with the inbox filter, the router's
intake and the lockstep clock codec. No exception escapes; every input ends counted
(accepted or dropped for a reason)."""
from __future__ import annotations

import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from comms import lockstep_clock
from comms.build import channel_from_scenario
from comms.mavlink_receiver import MavlinkReceiver
from comms.mavlink_vehicle import VEHICLE_REQUESTS, VehicleCodec, parse_request, request_target
from comms.messages import (READY, STATE, DecodeError, GammaMessage, InboxFilter, decode,
                            decode_truth, encode, encode_truth)
from comms.router import RouterCore
from runtime.config import load_scenario
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.server import VehicleServer

from conftest import PAPER

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LOADED = load_scenario(PAPER / "strategy2-event.toml")
_ENC = mav.MAVLink(None, 255, 190)


def _frames():
    """Well-formed frames of every request type with hostile field values, and raw bytes."""
    f32 = st.floats(allow_nan=True, allow_infinity=True, width=32)
    u8, u16, i32 = st.integers(0, 255), st.integers(0, 65535), st.integers(-2**31, 2**31 - 1)
    name = st.binary(min_size=0, max_size=16)
    encoders = [
        st.builds(lambda c, *p: _ENC.command_long_encode(1, 1, c, 0, *p), u16, *[f32] * 7),
        st.builds(lambda c, x, y, *p: _ENC.command_int_encode(1, 1, 0, c, 0, 0, *p, x, y, 0.0),
                  u16, i32, i32, *[f32] * 4),
        st.builds(lambda b, c: _ENC.set_mode_encode(1, b, c), u8, st.integers(0, 2**32 - 1)),
        st.builds(lambda n, v, t: _ENC.param_set_encode(1, 1, n, v, t), name, f32, u8),
        st.builds(lambda n, i: _ENC.param_request_read_encode(1, 1, n, i), name, st.integers(-32768, 32767)),
        st.builds(lambda n, t: _ENC.mission_count_encode(1, 1, n, t), u16, u8),
        st.builds(lambda s, fr, c, x, y, z: _ENC.mission_item_int_encode(
            1, 1, s, fr, c, 0, 1, 0, 0, 0, 0, x, y, z, 0), u16, u8, u16, i32, i32, f32),
        st.builds(lambda s, t: _ENC.mission_request_int_encode(1, 1, s, t), u16, u8),
        st.builds(lambda i, r, s: _ENC.request_data_stream_encode(1, 1, i, r, s), u8, u16, u8),
        st.builds(lambda p: _ENC.file_transfer_protocol_encode(0, 1, 1, list(p)), st.binary(min_size=251, max_size=251)),
        st.builds(lambda n, v: _ENC.named_value_float_encode(0, n[:10], v), name, f32),
        st.builds(lambda t, vx, r, m, fr: _ENC.set_position_target_local_ned_encode(
            t, 1, 1, fr, m, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, r), st.integers(0, 2**32 - 1), f32, f32, u16, u8),
    ]
    packed = st.one_of(*encoders).map(lambda m: m.pack(_ENC))
    return st.one_of(packed, st.binary(max_size=300),
                     packed.flatmap(lambda b: st.integers(0, len(b) - 1).map(
                         lambda i: b[:i] + bytes([b[i] ^ 0x5A]) + b[i + 1:])))


def _server():
    fc = flight_controller(LOADED, 1)
    codecs = {n: VehicleCodec(1, 1, "surface_boat") for n in ("companion", "gcs")}
    rates = {"companion": StreamRates({}), "gcs": StreamRates({"ATTITUDE": 4.0})}
    return VehicleServer(fc, codecs, rates, wall=time.monotonic)


@FUZZ
@given(st.lists(_frames(), min_size=1, max_size=8))
def test_vehicle_services_survive_any_gcs_traffic(datagrams):
    server, rx = _server(), MavlinkReceiver(expected_system=255, wanted=VEHICLE_REQUESTS,
                                            keep=VEHICLE_REQUESTS)
    for d in datagrams:
        rx.feed_signals(d)
    for msg in rx.inbox:
        target = request_target(msg)
        request = parse_request(msg)
        if request is not None and (target is None or target[0] in (0, 1)):
            server.handle("gcs", request, (255, 190), 1.0)
    server.take("gcs")
    c = rx.counters
    assert c["datagrams"] == len(datagrams)
    fc = server.fc
    assert all(abs(v) < float("inf") for v in fc.params.values().values())   # never a NaN kept
    assert fc.setpoint == (0.0, 0.0)                                          # GCS never steers


@FUZZ
@given(st.lists(_frames(), min_size=1, max_size=8))
def test_the_autopilot_intake_survives_anything(datagrams):
    rx = MavlinkReceiver(expected_system=1, wanted=frozenset({"ODOMETRY", "HEARTBEAT"}),
                         keep=frozenset({"COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE"}))
    for d in datagrams:
        for sig in rx.feed_signals(d):
            assert all(abs(v) < float("inf") for v in sig[1:])


@FUZZ
@given(st.binary(min_size=0, max_size=80), st.floats(0, 1e4))
def test_gamma_codec_and_inbox_filter_count_every_payload(payload, now):
    f = InboxFilter(2, [1, 3], {1: 0.0, 3: 0.0}, 10.0)
    got = f.accept_payload(payload, now)
    assert (got is not None) + sum(f.dropped.values()) == 1


@FUZZ
@given(st.integers(0, 2**32 - 1), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True), st.integers(0, 3), st.integers(0, 255))
def test_gamma_messages_with_hostile_fields(seq, t_send, gamma, kind, sender):
    try:
        payload = encode(GammaMessage(sender, seq, t_send, gamma, kind))
    except (struct.error, ValueError, OverflowError):
        return
    f = InboxFilter(2, [1, 3], {1: 0.0, 3: 0.0}, 10.0)
    msg = f.accept_payload(payload, 1.0)
    assert (msg is not None) + sum(f.dropped.values()) == 1
    if msg is not None and kind == STATE:
        assert abs(msg.gamma) <= 20.0 + 10.0 * abs(msg.t_send)


@FUZZ
@given(st.lists(st.tuples(st.integers(1, 3), st.binary(max_size=80)), min_size=1, max_size=20))
def test_router_intake_counts_garbage_and_never_raises(items):
    router = RouterCore(channel_from_scenario(LOADED.scenario), (1, 2, 3), 100_000)
    readys = truths = 0
    for vehicle, payload in items:
        router.on_payload(vehicle, payload)
        router.on_truth(vehicle, payload)
        try:
            m = decode(payload)
            readys += m.kind == READY and m.sender == vehicle   # fences: not counted
        except DecodeError:
            pass
        try:
            decode_truth(payload)
            truths += 1
        except DecodeError:
            pass
    assert sum(router.received.values()) + readys == len(items)       # every payload counted
    truth_rejected = sum(n for k, n in router.rejected.items() if k.startswith("truth_"))
    assert truth_rejected + truths == len(items)
    gamma_rejected = sum(n for k, n in router.rejected.items() if not k.startswith("truth_"))
    assert gamma_rejected + router.channel.counts()["messages_submitted"] + readys == len(items)


@FUZZ
@given(st.binary(max_size=40))
def test_clock_marks_decode_or_say_why(datagram):
    try:
        lockstep_clock.decode_mark(datagram)
    except DecodeError as exc:
        assert exc.reason


ACOUSTIC = load_scenario(PAPER / "strategy2-event.toml", ["channel.medium=acoustic"])


@FUZZ
@given(st.lists(st.tuples(st.integers(1, 3), st.integers(-5, 40), st.floats(-1e3, 1e3),
                          st.booleans()), min_size=1, max_size=30))
def test_router_with_true_positions_refuses_stamps_outside_the_lockstep_window(items):
    """The acoustic medium (and distance delays) ask for the plants' true positions at a
    message's stamp: a stamp long past or far ahead is refused and counted, never a
    KeyError in the router, and every message is counted once."""
    router = RouterCore(channel_from_scenario(ACOUSTIC.scenario), (1, 2, 3), 100_000,
                        positions_needed=True)
    seqs = {1: 0, 2: 0, 3: 0}
    for i in (1, 2, 3):
        router.on_payload(i, encode(GammaMessage(i, 0, 0.0, 0.0, READY)))   # the fences
    tick, sent = 0, 0
    for vehicle, stamp_tick, gamma, advance in items:
        seqs[vehicle] += 1
        router.on_payload(vehicle, encode(GammaMessage(vehicle, seqs[vehicle],
                                                       stamp_tick * 0.1, gamma, STATE)))
        sent += 1
        if advance:   # every plant's truth of this tick, then every vehicle READY(tick + 1)
            for i in (1, 2, 3):
                router.on_truth(i, encode_truth(tick, 10.0 * i, 0.0))
            tick += 1
            for i in (1, 2, 3):
                router.on_ready(i, tick, router.received[i])
    assert sum(router.received.values()) == sent
    assert sum(router.rejected.values()) + len(router.deferred) + _submitted_messages(router) == sent


@pytest.mark.parametrize("medium", ["links", "acoustic"])
def test_a_stamp_near_the_top_of_the_float_is_refused_and_the_router_goes_on(medium):
    """A t_send of 1.7e308 (round(t * 1e6) overflows) is refused at decode, counted, and
    the next message goes through; before, the router's loop died of an OverflowError."""
    loaded = ACOUSTIC if medium == "acoustic" else LOADED
    router = RouterCore(channel_from_scenario(loaded.scenario), (1, 2, 3), 100_000)
    for i in (1, 2, 3):
        router.on_payload(i, encode(GammaMessage(i, 0, 0.0, 0.0, READY)))   # the fences
    router.on_payload(1, encode(GammaMessage(1, 1, 1.7e308, 0.0, STATE)))
    assert router.rejected == {"out_of_range": 1}
    router.on_payload(1, encode(GammaMessage(1, 2, 0.1, 0.0, STATE)))   # tick 0's stamp
    assert router.rejected == {"out_of_range": 1}
    assert _submitted_messages(router) == 1


def _submitted_messages(router) -> int:
    """Messages (not copies) the channel has taken: one ledger record per recipient."""
    return len({(r.src, r.seq) for r in router.channel.ledger})


@FUZZ
@given(st.integers(0, 2**32 - 1), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True), st.integers(0, 8), st.integers(0, 255),
       st.integers(0, 2**32 - 1), st.integers(0, 65535))
def test_any_message_the_router_accepts_crosses_the_compact_frame_clamped(seq, t_send, gamma,
                                                                           kind, sender, ack_seq,
                                                                           ack_sender):
    """Whatever valid gamma message reaches the acoustic medium (hostile stamps, huge
    gammas, any seq): its compact frame encodes, decodes, and carries values within the
    frame's fields (clamped, never wrapped), or the wire codec refused it before."""
    from comms.acoustic_frames import decode_frame, encode_frame
    try:
        msg = decode(encode(GammaMessage(sender, seq, t_send, gamma, kind, ack_sender, ack_seq)))
    except (struct.error, ValueError, OverflowError, DecodeError):
        return
    got = decode_frame(encode_frame(msg), "compact", lambda i: seq if i == sender else ack_seq)
    assert (got.sender, got.kind, got.seq) == (msg.sender, msg.kind, msg.seq)
    assert 0.0 <= got.t_send <= (2**32 - 1) / 1000 and abs(got.t_send - msg.t_send) <= 5e-4 \
        or msg.t_send * 1000 > 2**32 - 1
    scale = 1000.0
    assert abs(got.gamma) <= (2**31 - 1) / scale
    if abs(msg.gamma * scale) < 2**31 - 1:
        assert abs(got.gamma - msg.gamma) <= 0.5 / scale + 1e-12

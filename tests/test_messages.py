"""comms.messages: gamma message codec and the inbox filter."""
import math
import struct

import pytest

from comms.messages import (ACK, MAGIC, MAX_ABS_GAMMA, MAX_EPOCH_S, SCHEMA_VERSION, STATE,
                            WIRE_SIZE, DecodeError, GammaMessage, InboxFilter, decode, encode)

FMT = struct.Struct("<BBBBHHHHIIdd")


def raw(magic=MAGIC, version=SCHEMA_VERSION, kind=STATE, sender=2, ack_sender=0, seq=1,
        ack_seq=0, t_send=1.0, gamma=3.0):
    return FMT.pack(magic, version, kind, 0, sender, 0, ack_sender, 0, seq, ack_seq, t_send, gamma)


def test_wire_size_matches_field_list():
    # 4 x u8 + 4 x u16 + 2 x u32 + 2 x f64 = 36 bytes
    assert WIRE_SIZE == 4 + 4 * 2 + 2 * 4 + 2 * 8 == 36
    assert len(encode(GammaMessage(1, 0, 0.0, 0.0))) == WIRE_SIZE


@pytest.mark.parametrize("msg", [
    GammaMessage(1, 0, 0.0, 0.0),
    GammaMessage(3, 17, 12.3456789012345, -0.1 + 0.2),
    GammaMessage(255, 2**32 - 1, 1e5, math.pi, ACK, 2, 41),
    GammaMessage(2, 5, 0.1, -MAX_ABS_GAMMA),
    GammaMessage(2, 5, 0.1, 5e-324),                  # subnormal survives bit for bit
])
def test_round_trip_is_exact(msg):
    out = decode(encode(msg))
    assert out == msg
    assert out.gamma.hex() == msg.gamma.hex() and out.t_send.hex() == msg.t_send.hex()


def test_encode_is_little_endian_with_magic_first():
    b = encode(GammaMessage(0x0102, 7, 0.0, 1.0))
    assert b[0] == 0x47 and b[1] == SCHEMA_VERSION and b[4:6] == b"\x02\x01"


@pytest.mark.parametrize("payload, reason", [
    (b"", "malformed"),
    (raw()[:-1], "malformed"),
    (raw() + b"\x00", "malformed"),
    (raw(magic=0x48), "malformed"),
    (raw(kind=250), "malformed"),
    (raw(version=1), "version"),
    (raw(version=0), "version"),
    (raw(gamma=float("nan")), "non_finite"),
    (raw(gamma=float("inf")), "non_finite"),
    (raw(gamma=float("-inf")), "non_finite"),
    (raw(t_send=float("nan")), "non_finite"),
    (raw(gamma=MAX_ABS_GAMMA * 1.0000001), "out_of_range"),
    (raw(gamma=-2e7), "out_of_range"),
    (raw(t_send=-1e-9), "out_of_range"),
    (raw(t_send=MAX_EPOCH_S * 1.0000001), "out_of_range"),   # year 2286 and beyond
    (raw(t_send=1.7e308), "out_of_range"),                   # round(t * 1e6) would overflow
])
def test_decode_errors_have_reasons(payload, reason):
    with pytest.raises(DecodeError) as exc:
        decode(payload)
    assert exc.value.reason == reason
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("gamma, t_send", [(MAX_ABS_GAMMA, 0.0), (-MAX_ABS_GAMMA, 5.0)])
def test_range_limits_are_inclusive(gamma, t_send):
    assert decode(raw(gamma=gamma, t_send=t_send)).gamma == gamma


def new_filter():
    return InboxFilter(own_id=1, known_senders=[2, 3])


def test_filter_accepts_fresh_messages():
    f = new_filter()
    assert f.accept(GammaMessage(2, 1, 0.1, 1.0))
    assert f.accept(GammaMessage(2, 2, 0.2, 1.1))
    assert f.accept(GammaMessage(3, 1, 0.1, 0.5))      # sequence numbers are per sender
    assert f.accept(GammaMessage(2, 1, 0.1, 0.0, ACK, 1, 9))   # and per kind
    assert f.accepted == 4 and sum(f.dropped.values()) == 0


@pytest.mark.parametrize("msgs, reason", [
    ([GammaMessage(9, 1, 0.1, 1.0)], "unknown_sender"),
    ([GammaMessage(1, 1, 0.1, 1.0)], "own_message"),
    ([GammaMessage(2, 4, 0.1, 1.0), GammaMessage(2, 4, 0.1, 1.0)], "duplicate"),
    ([GammaMessage(2, 4, 0.1, 1.0), GammaMessage(2, 3, 0.2, 1.0)], "duplicate"),   # older seq
    ([GammaMessage(2, 4, 0.5, 1.0), GammaMessage(2, 5, 0.4, 1.0)], "stale"),
])
def test_filter_drops_and_counts(msgs, reason):
    f = new_filter()
    results = [f.accept(m) for m in msgs]
    assert results[-1] is False
    assert f.dropped[reason] == 1 and sum(f.dropped.values()) == 1
    assert f.accepted == len(msgs) - 1


def test_dropped_message_does_not_advance_last_seen():
    f = new_filter()
    f.accept(GammaMessage(2, 4, 0.5, 1.0))
    assert not f.accept(GammaMessage(2, 9, 0.4, 1.0))    # stale, must not record seq 9
    assert f.accept(GammaMessage(2, 5, 0.6, 1.2))


def test_same_time_newer_seq_is_accepted():
    f = new_filter()
    assert f.accept(GammaMessage(2, 1, 0.5, 1.0)) and f.accept(GammaMessage(2, 2, 0.5, 1.0))


@pytest.mark.parametrize("payload, reason", [
    (b"\x00" * 10, "malformed"),
    (raw(magic=0), "malformed"),
    (raw(version=9), "version"),
    (raw(gamma=float("nan")), "non_finite"),
    (raw(gamma=1e300), "out_of_range"),
    (raw(sender=1), "own_message"),
    (raw(sender=42), "unknown_sender"),
])
def test_accept_payload_counts_every_reason(payload, reason):
    f = new_filter()
    assert f.accept_payload(payload) is None
    assert dict(f.dropped) == {reason: 1} and f.accepted == 0


def test_accept_payload_returns_message():
    f = new_filter()
    msg = GammaMessage(3, 8, 2.5, 4.25)
    assert f.accept_payload(encode(msg)) == msg
    assert f.accept_payload(encode(msg)) is None and f.dropped["duplicate"] == 1

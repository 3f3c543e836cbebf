"""Long STATUSTEXTs (comms/statustext.py): sent as MAVLink 2 chunks, read back whole by
pymavlink (its decoded id / chunk_seq) and by MAVProxy's own reassembly rule; lost and
hostile chunks; and the refusal reason a bring-up reports is the refusal's own text."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.companion import BringUp
from comms.mavlink_vehicle import CMD_ARM_DISARM, CMD_DO_SET_MODE, VehicleCodec, text_chunk
from comms.statustext import MAX_PENDING, TEXT_BYTES, TextAssembler, chunks

HANDOVER = "CPF stopped commanding: vehicle not in GUIDED (operator)"   # 56 bytes


def _decode(packets: list[bytes]):
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for p in packets:
        out.extend(parser.parse_buffer(p) or [])
    return out


@pytest.mark.parametrize("n", [0, 1, 49, 50, 51, 99, 100, 101, 240])
def test_a_text_goes_as_chunks_and_comes_back_whole(n):
    text = "".join(chr(ord("a") + i % 26) for i in range(n))
    codec = VehicleCodec(1, 1, "surface_boat")
    msgs = _decode(codec.statustext("warning", text))
    assert all(m.get_type() == "STATUSTEXT" for m in msgs)
    assert len(msgs) == (1 if n <= TEXT_BYTES else n // TEXT_BYTES + 1)
    ids = {text_chunk(m)[0] for m in msgs}
    assert ids == ({0} if n <= TEXT_BYTES else {1})
    assert [text_chunk(m)[1] for m in msgs] == list(range(len(msgs)))
    asm = TextAssembler()
    whole = [t for m in msgs for t in asm.feed(1, *text_chunk(m), m.text)]
    assert whole == [text]
    # MAVProxy's rule (mavproxy_link.py): a chunk of other than 50 bytes, or id 0, is the last
    last = msgs[-1]
    assert len(last.text) != 50 or text_chunk(last)[0] == 0


def test_the_handover_text_is_no_longer_cut():
    codec = VehicleCodec(2, 191, "surface_boat")
    msgs = _decode(codec.statustext("warning", HANDOVER))
    asm = TextAssembler()
    assert [t for m in msgs for t in asm.feed(2, *text_chunk(m), m.text)] == [HANDOVER]


def test_successive_long_texts_get_their_own_ids():
    codec = VehicleCodec(1, 1, "surface_boat")
    first = _decode(codec.statustext("info", "x" * 60))
    second = _decode(codec.statustext("info", "y" * 60))
    assert text_chunk(first[0])[0] != text_chunk(second[0])[0]


def test_a_lost_chunk_gives_up_the_text_marked_and_holds_nothing_back():
    asm = TextAssembler()
    parts = chunks("a" * 120, 7)                       # 3 chunks
    assert asm.feed(1, parts[0][0], parts[0][1], parts[0][2].decode()) == []
    assert asm.feed(1, parts[2][0], parts[2][1], parts[2][2].decode()) == ["a" * 50 + "[...]"]
    assert asm.incomplete == 1
    assert asm.feed(1, 0, 0, "next") == ["next"]       # the next text comes at once
    # a sequence whose start was lost: its last chunk is shown, marked
    assert asm.feed(1, 9, 3, "tail") == ["[...]tail"]


def test_hostile_chunks_keep_memory_bounded():
    asm = TextAssembler()
    for i in range(1, 1000):                           # never-finished sequences
        asm.feed(1, i, 0, "z" * 50)
    assert len(asm._open) <= MAX_PENDING
    assert asm.feed(1, 5000, 0, "short")[-1] == "short"   # (an evicted one given up first)
    assert chunks("q" * 10_000, 1)[-1][2].endswith(b"...")   # capped, said so


class _Proc:
    vid = 2


def _bring_up(texts, sent_at=10.0):
    up = BringUp(_Proc(), None, 1.0, now=lambda: 0.0)
    up.sent_at = sent_at
    up.reasons = texts
    return up


def test_the_refusal_reason_is_the_one_that_belongs_to_it():
    """ArduPilot says why it refuses to arm ("Arm: ...") among other news ("Field
    Elevation Set"); the reason reported is the arming one, sent since the attempt, not
    the newest text, nor an older attempt's."""
    up = _bring_up([(9.0, 4, "Arm: Compass not calibrated"),       # an older attempt's
                    (10.1, 4, "Arm: Gyros inconsistent"),
                    (10.2, 6, "Field Elevation Set: 0m")])
    assert up.reason(CMD_ARM_DISARM) == "Arm: Gyros inconsistent"
    up = _bring_up([(10.1, 2, "Flight mode change failed"), (10.2, 6, "EKF3 IMU0 origin set")])
    assert up.reason(CMD_DO_SET_MODE) == "Flight mode change failed"
    up = _bring_up([(10.1, 3, "Throttle failsafe on"), (10.2, 6, "GPS 1: detected")])
    assert up.reason(CMD_ARM_DISARM) == "Throttle failsafe on"   # the gravest, lacking words
    assert _bring_up([(9.0, 4, "Arm: old")]).reason(CMD_ARM_DISARM) is None


def test_the_companions_texts_reach_a_gcs_whole_and_a_flood_is_counted():
    """The vehicle forwards its companion's STATUSTEXTs to a ground station, put back
    together; more than TEXTS_PER_S in a second of sim time are counted, not forwarded."""
    import time

    from comms.mavlink_vehicle import Text
    from comms.statustext import chunks
    from runtime.config import load_scenario
    from sil.vehicle.build import flight_controller
    from sil.vehicle.firmware.streams import StreamRates
    from sil.vehicle.server import TEXTS_PER_S, VehicleServer
    from conftest import PAPER
    loaded = load_scenario(PAPER / "strategy2-event.toml")
    codecs = {n: VehicleCodec(1, 1, "submarine") for n in ("companion", "gcs")}
    server = VehicleServer(flight_controller(loaded, 1), codecs,
                           {n: StreamRates({}) for n in codecs}, wall=time.monotonic)
    for text_id, seq, raw in chunks(HANDOVER, 3):
        server.handle("companion", Text("warning", raw.decode(), text_id, seq), (1, 191), 1.0)
    for i in range(3 * TEXTS_PER_S):                  # a flood within the same second
        server.handle("companion", Text("info", f"news {i}"), (1, 191), 1.5)
    asm = TextAssembler()
    got = [t for m in _decode(server.take("gcs")) for t in asm.feed(1, *text_chunk(m), m.text)]
    assert got[0] == HANDOVER and len(got) == TEXTS_PER_S
    assert server.refusals["texts"]["rate"] == 2 * TEXTS_PER_S + 1
    server.handle("companion", Text("info", "a second later"), (1, 191), 2.6)
    assert [m.text for m in _decode(server.take("gcs"))] == ["a second later"]

"""Lockstep clock marks: codec, and the ports they use (comms/lockstep_clock.py)."""
from __future__ import annotations

import struct
from pathlib import Path

import pytest

from comms.lockstep_clock import END, MARK_SIZE, READY, RELEASE, ClockMark, decode_mark, encode_mark
from comms.messages import DecodeError
from runtime.config import load_scenario
from runtime.endpoints import (autopilot_address, autopilot_clock_address, plant_address,
                               router_clock_address)
from runtime.ports import ports_needed

PAPER = Path(__file__).resolve().parent.parent / "configs" / "paper"


@pytest.mark.parametrize("mark", [ClockMark(READY, 1, 0, 0), ClockMark(RELEASE, 3, 5199, 112),
                                  ClockMark(READY, 65535, 2**32 - 1, 2**64 - 1),
                                  ClockMark(READY, 2, 380, 7, 380), ClockMark(END, 1, 385, 12)])
def test_mark_round_trip(mark):
    data = encode_mark(mark)
    assert len(data) == MARK_SIZE == 22
    assert decode_mark(data) == mark


def test_bad_marks_are_refused_with_a_reason():
    good = encode_mark(ClockMark(RELEASE, 2, 10, 4))
    v1 = struct.pack("<2sBBHIQ", b"CK", 1, RELEASE, 2, 10, 4)   # the 18-byte version 1
    cases = {"malformed": [b"", good[:-1], good + b"\x00", b"XX" + good[2:]],
             "version": [good[:2] + bytes([1]) + good[3:], good[:2] + bytes([3]) + good[3:], v1],
             "kind": [good[:3] + bytes([0]) + good[4:], good[:3] + bytes([9]) + good[4:]],
             # arrived only on a READY, and by the end of tick k - 1 at the latest
             "arrived": [encode_mark(ClockMark(RELEASE, 2, 10, 4, 1)),
                         encode_mark(ClockMark(END, 2, 10, 4, 3)),
                         encode_mark(ClockMark(READY, 2, 10, 4, 11)),
                         encode_mark(ClockMark(READY, 2, 0, 0, 2**32 - 1))]}
    for reason, datagrams in cases.items():
        for d in datagrams:
            with pytest.raises(DecodeError) as exc:
                decode_mark(d)
            assert exc.value.reason == reason
    with pytest.raises(struct.error):
        encode_mark(ClockMark(READY, 1, -1, 0))   # a tick is never negative


def test_clock_ports_are_distinct_and_reserved():
    scn = load_scenario(PAPER / "strategy2-event.toml").scenario
    ids = [v.id for v in scn.vehicles]
    udp = [router_clock_address(scn)[1]]
    for i in ids:
        udp += [plant_address(scn, i)[1], autopilot_address(scn, i)[1],
                autopilot_clock_address(scn, i)[1]]
    assert len(set(udp)) == len(udp) and scn.endpoints.base_port not in udp
    assert sorted(p for kind, p in ports_needed(scn.endpoints.base_port, ids) if kind == "udp") \
        == sorted(udp)

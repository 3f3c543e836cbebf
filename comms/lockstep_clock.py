"""Lockstep clock marks between the autopilots and the router, over UDP (docs/design.md section 5).

Lockstep needs a barrier per tick: the router may release what is due by t_k only
once every vehicle has sent all it had to send in tick k-1. The marks of that
barrier are simulation control, not gamma messages, so they travel outside Zenoh,
on one UDP socket per autopilot and one at the router (measured: the 3-vehicle
barrier costs about half the CPU of the same marks through Zenoh, and the whole
lockstep run goes from ~235x to ~300x real time). The gamma messages themselves
stay on Zenoh, through the router's channel model.

Ordering across the two transports is by counting, not by arrival:
- READY(k, count) from vehicle i: "I have finished tick k-1 and have put ``count``
  gamma messages on my Zenoh ``tx`` key so far"; the router acts on it once it has
  received that many from i (so a READY can overtake data and nothing changes);
- RELEASE(k, count) to vehicle i: "everything due to you by t_k has been put on
  your ``rx`` key: ``count`` payloads since the start"; vehicle i runs tick k once it
  holds the mark and that many payloads.
- END(k) to vehicle i (docs/design.md section 5, "The end of a run"): sent instead
  of RELEASE(k) when tick k is past the run's last tick K = k - 1; nothing due after
  t_k is released, and vehicle i stops after tick K.
A READY also says whether the sender's target has reached the end of its path: its
``arrived`` field is 1 + the tick k_i at which it arrived (its gamma after that
tick's step >= the centre path's length), 0 while it has not; so a lost READY loses
nothing (every later one repeats k_i), and k_i <= k - 1 (arrived by the end of tick
k - 1), or the mark is refused.
Every vehicle first puts a READY(0) gamma message on Zenoh (the fence: it reaches
the router after the vehicle's subscription, and once it has, the vehicle's puts
are being routed), repeated with READY(0) until RELEASE(0) comes; the router acts
on no READY of a vehicle before its fence, and fences are not counted. A lost mark
is recovered by the vehicle re-sending READY(k) on silence; the router answers a
repeated READY(k) with the marks of ticks >= k again.

Wire format, version 2, little endian, 22 bytes: magic 'CK' | version (u8) | kind (u8)
| vehicle id (u16) | tick (u32) | count (u64) | arrived (u32: READY only, 0 otherwise).
Kinds: READY 1, RELEASE 2, END 3; any other kind, another version (version 1 had 18
bytes and no ``arrived``) or an ``arrived`` out of place is refused (``DecodeError``).
"""
from __future__ import annotations

import struct
from typing import NamedTuple

from comms.messages import DecodeError

MAGIC = b"CK"
VERSION = 2
READY, RELEASE, END = 1, 2, 3
_MARK = struct.Struct("<2sBBHIQI")
MARK_SIZE = _MARK.size


class ClockMark(NamedTuple):
    kind: int          # READY (vehicle -> router), RELEASE or END (router -> vehicle)
    vehicle_id: int    # the sender of a READY, the addressee of a RELEASE / END
    tick: int          # k
    count: int         # gamma messages the sender put on its tx key / payloads put on
                       # the addressee's rx key
    arrived: int = 0   # READY: 1 + the sender's arrival tick k_i (0: not arrived)


def encode_mark(mark: ClockMark) -> bytes:
    return _MARK.pack(MAGIC, VERSION, mark.kind, mark.vehicle_id, mark.tick, mark.count,
                      mark.arrived)


def decode_mark(data: bytes) -> ClockMark:
    """The mark in ``data``; ``DecodeError`` (reason malformed / version / kind /
    arrived) else."""
    if len(data) >= 3 and data[:2] == MAGIC and data[2] != VERSION:
        raise DecodeError("version", f"clock mark version {data[2]}, expected {VERSION}")
    if len(data) != MARK_SIZE or data[:2] != MAGIC:
        raise DecodeError("malformed", f"{len(data)} bytes")
    _, version, kind, vid, tick, count, arrived = _MARK.unpack(data)
    if kind not in (READY, RELEASE, END):
        raise DecodeError("kind", f"clock mark kind {kind}")
    if arrived and (kind != READY or arrived > tick):
        # a target arrives at a tick it has finished: k_i <= k - 1 in READY(k)
        raise DecodeError("arrived", f"clock mark kind {kind}, tick {tick}, arrived {arrived}")
    return ClockMark(kind, vid, tick, count, arrived)

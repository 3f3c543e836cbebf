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
Every vehicle first puts a READY(0) gamma message on Zenoh (the fence: it reaches
the router after the vehicle's subscription, and once it has, the vehicle's puts
are being routed), repeated with READY(0) until RELEASE(0) comes; the router acts
on no READY of a vehicle before its fence, and fences are not counted. A lost mark
is recovered by the vehicle re-sending READY(k) on silence; the router answers a
repeated READY(k) with the marks of ticks >= k again.

Wire format, little endian, 18 bytes: magic 'CK' | version (u8) | kind (u8)
| vehicle id (u16) | tick (u32) | count (u64).
"""
from __future__ import annotations

import struct
from typing import NamedTuple

from comms.messages import DecodeError

MAGIC = b"CK"
VERSION = 1
READY, RELEASE = 1, 2
_MARK = struct.Struct("<2sBBHIQ")
MARK_SIZE = _MARK.size


class ClockMark(NamedTuple):
    kind: int          # READY (vehicle -> router) or RELEASE (router -> vehicle)
    vehicle_id: int    # the sender of a READY, the addressee of a RELEASE
    tick: int          # k
    count: int         # gamma messages the sender put on its tx key / payloads put on
                       # the addressee's rx key


def encode_mark(mark: ClockMark) -> bytes:
    return _MARK.pack(MAGIC, VERSION, mark.kind, mark.vehicle_id, mark.tick, mark.count)


def decode_mark(data: bytes) -> ClockMark:
    """The mark in ``data``; ``DecodeError`` (reason malformed / version / kind) else."""
    if len(data) != MARK_SIZE or data[:2] != MAGIC:
        raise DecodeError("malformed", f"{len(data)} bytes")
    _, version, kind, vid, tick, count = _MARK.unpack(data)
    if version != VERSION:
        raise DecodeError("version", f"clock mark version {version}, expected {VERSION}")
    if kind not in (READY, RELEASE):
        raise DecodeError("kind", f"clock mark kind {kind}")
    return ClockMark(kind, vid, tick, count)

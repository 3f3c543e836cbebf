"""MAVLink 2 framing of single unsigned frames at C speed (stdlib only).

pymavlink's general parser costs ~10 us a packet hot and 3-4x that in a lockstep
run (cold caches, 7 processes on 2 cores), its encoders ~4 us: measured, they were
the largest items of a vehicle-tick after the dynamics. The link's messages are one
unsigned frame per datagram, so they can be framed and checked with ``struct`` and
``binascii`` alone. Everything unusual on receipt (signed frames, several frames in
one datagram, junk, a bad CRC) is left to pymavlink, so its error accounting stays
the only one. ``comms.mavlink_layouts`` passes in the message layouts (from
pymavlink's definitions) and the codec's tests assert byte-for-byte equality with
pymavlink both ways.

Frame layout (MAVLink 2, unsigned): magic 0xFD, payload length, incompat flags,
compat flags, seq, sysid, compid, msgid (24 bit little endian), payload, CRC-16/
MCRF4XX (little endian) over everything after the magic plus the message's
CRC_EXTRA byte. Trailing zero bytes of the payload are not sent (the receiver pads).
"""
from __future__ import annotations

import binascii
import struct

MAGIC_V2 = 0xFD
HEADER_LEN = 10     # magic .. msgid
CHECKSUM_LEN = 2
_HEADER = struct.Struct("<BBBBBBBHB")   # magic, len, incompat, compat, seq, sys, comp, msgid lo16, hi8
_CRC = struct.Struct("<H")

# CRC-16/MCRF4XX is the bit-reflected CCITT CRC: reverse the bits of every byte,
# run binascii's (non-reflected) CRC-CCITT, and reverse the 16-bit result.
_REVERSED = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data`` from ``crc``."""
    # crc_hqx takes the register un-reflected: reflect the start value in, the result out
    start = _REVERSED[crc >> 8] | _REVERSED[crc & 0xFF] << 8
    c = binascii.crc_hqx(data.translate(_REVERSED), start)
    return _REVERSED[c >> 8] | _REVERSED[c & 0xFF] << 8


class Layout:
    """One message's wire layout: id, CRC_EXTRA and payload struct (wire field order)."""

    __slots__ = ("msg_id", "crc_extra", "payload", "size", "_extra")

    def __init__(self, msg_id: int, crc_extra: int, payload_format: str):
        self.msg_id = msg_id
        self.crc_extra = crc_extra
        self.payload = struct.Struct(payload_format)
        self.size = self.payload.size
        self._extra = bytes((crc_extra,))

    def frame(self, seq: int, system_id: int, component_id: int, *fields) -> bytes:
        """One unsigned MAVLink 2 frame of this message (trailing payload zeros cut)."""
        body = self.payload.pack(*fields).rstrip(b"\x00") or b"\x00"  # at least one byte
        head = _HEADER.pack(MAGIC_V2, len(body), 0, 0, seq, system_id, component_id,
                            self.msg_id & 0xFFFF, self.msg_id >> 16)
        crc = crc_mcrf4xx(head[1:] + body + self._extra)
        return head + body + _CRC.pack(crc)

    def unframe(self, datagram: bytes) -> tuple | None:
        """The payload fields of ``datagram`` if it is exactly one unsigned, intact
        frame of this message; None otherwise (the caller falls back to pymavlink).
        Header fields are not checked here beyond framing; see ``frame_header``."""
        n = len(datagram)
        plen = n - HEADER_LEN - CHECKSUM_LEN
        if plen < 1 or plen > self.size or datagram[1] != plen or datagram[0] != MAGIC_V2 \
                or datagram[2] != 0:
            return None
        if (datagram[7] | datagram[8] << 8 | datagram[9] << 16) != self.msg_id:
            return None
        body_end = HEADER_LEN + plen
        if crc_mcrf4xx(datagram[1:body_end] + self._extra) != _CRC.unpack_from(datagram, body_end)[0]:
            return None
        payload = datagram[HEADER_LEN:body_end]
        if plen < self.size:
            payload += bytes(self.size - plen)
        return self.payload.unpack(payload)


def frame_msg_id(datagram: bytes) -> int | None:
    """Message id of a datagram that starts like an unsigned MAVLink 2 frame, else None."""
    if len(datagram) < HEADER_LEN + CHECKSUM_LEN or datagram[0] != MAGIC_V2 or datagram[2] != 0:
        return None
    return datagram[7] | datagram[8] << 8 | datagram[9] << 16

"""Modem frames of the acoustic medium (docs/channel.md "Acoustic medium").

Each gamma message (comms/messages.py) crosses the acoustic medium as one modem frame.
The medium delivers what the frame carries: it encodes the frame, decodes it back and
hands the recipient ``encode(decoded)``, so the quantisation below is real and the
same in every mode.

``encoding = "compact"`` (default, 18 bytes, fits the 32-byte Micro-Modem frame),
little endian:
    kind (u8) | sender (u8) | dst (u8) | ack_sender (u8) | seq mod 2^16 (u16)
    | ack_seq mod 2^16 (u16) | t_send [ms] (u32) | value (i32) | CRC-16 (u16)
- ``seq`` / ``ack_seq`` carry their low 16 bits; the decoder takes the full number as
  the one with those low bits nearest to a reference: for ``seq`` the highest seq the
  medium has had from the sender, for ``ack_seq`` the highest from ``ack_sender`` (the
  vehicle whose message is answered). Exact while the true number is within 32767 of
  the reference (senders count up by one per message).
- ``t_send`` in whole milliseconds (quantisation error <= 0.5 ms; saturates at
  2^32 - 1 ms, 49.7 days).
- ``value``: a STATE's gamma in whole millimetres (error <= 0.5 mm; saturates at
  +-2147.48 km), an ACK's update time in whole milliseconds (error <= 0.5 ms).
- ids above 255 (none in a valid scenario: ids are 1..255) cannot be framed: an
  ``ack_sender`` above 255 is sent as 0 (none); the medium never frames a ``dst`` it
  has no recipient for.
- CRC-16/CCITT (``binascii.crc_hqx``, initial value 0xFFFF) over the 16 bytes before it.

``encoding = "full"``: the 36-byte wire message itself (comms/messages.py), exact.
"""
from __future__ import annotations

import binascii
import struct

from comms.messages import ACK, WIRE_SIZE, DecodeError, GammaMessage, decode, encode

ENCODINGS = ("compact", "full")
_COMPACT = struct.Struct("<BBBBHHIi")
_CRC = struct.Struct("<H")
COMPACT_SIZE = _COMPACT.size + _CRC.size   # 18 bytes
CRC_INIT = 0xFFFF
_I32 = 2 ** 31 - 1
_U32 = 2 ** 32 - 1
MM_PER_M = 1000            # a STATE's ``value``: gamma in whole mm
MS_PER_S = 1000            # t_send and an ACK's ``value``: whole ms


class FrameError(ValueError):
    """A frame that does not decode (wrong size, CRC mismatch)."""


def frame_bytes(encoding: str) -> int:
    """The size [bytes] of every frame of ``encoding``."""
    if encoding == "compact":
        return COMPACT_SIZE
    if encoding == "full":
        return WIRE_SIZE
    raise ValueError(f"encoding {encoding!r}: allowed {ENCODINGS}")


def _clamp(x: int, low: int, high: int) -> int:
    return low if x < low else high if x > high else x


def encode_frame(msg: GammaMessage, encoding: str = "compact") -> bytes:
    """The frame of ``msg`` (compact: quantised as in the module docstring)."""
    if encoding == "full":
        return encode(msg)
    if encoding != "compact":
        raise ValueError(f"encoding {encoding!r}: allowed {ENCODINGS}")
    value = msg.gamma * (MS_PER_S if msg.kind == ACK else MM_PER_M)
    body = _COMPACT.pack(msg.kind & 0xFF, msg.sender & 0xFF, msg.dst & 0xFF,
                         msg.ack_sender if msg.ack_sender <= 255 else 0,
                         msg.seq & 0xFFFF, msg.ack_seq & 0xFFFF,
                         _clamp(round(msg.t_send * MS_PER_S), 0, _U32),
                         _clamp(round(value), -_I32, _I32))
    return body + _CRC.pack(binascii.crc_hqx(body, CRC_INIT))


def unwrap16(low16: int, reference: int) -> int:
    """The non-negative number with low 16 bits ``low16`` nearest to ``reference``."""
    full = reference + ((low16 - reference + 0x8000) & 0xFFFF) - 0x8000
    return full + 0x10000 if full < 0 else full


def decode_frame(frame: bytes, encoding: str, seq_reference) -> GammaMessage:
    """The message a frame carries; ``seq_reference(vehicle_id)`` -> the highest seq had
    from that vehicle (0 if none), to rebuild 16-bit sequence numbers."""
    if encoding == "full":
        try:
            return decode(frame)
        except DecodeError as exc:
            raise FrameError(str(exc)) from exc
    if len(frame) != COMPACT_SIZE:
        raise FrameError(f"{len(frame)} bytes, expected {COMPACT_SIZE}")
    body, (crc,) = frame[:_COMPACT.size], _CRC.unpack(frame[_COMPACT.size:])
    if binascii.crc_hqx(body, CRC_INIT) != crc:
        raise FrameError("CRC mismatch")
    kind, sender, dst, ack_sender, seq16, ack16, t_ms, value = _COMPACT.unpack(body)
    seq = unwrap16(seq16, seq_reference(sender))
    ack_seq = unwrap16(ack16, seq_reference(ack_sender)) if ack_sender else ack16
    gamma = value / (MS_PER_S if kind == ACK else MM_PER_M)
    return GammaMessage(sender, seq, t_ms / MS_PER_S, gamma, kind, ack_sender, ack_seq, dst)

"""MAVLink 2 message signing (mavlink.io "Message Signing"), verified before it is trusted.

Signed frame: incompat flag 0x01 set (and covered by the CRC), then after the CRC
13 bytes: link_id (1), timestamp (6, little endian, 10 us units since 2015-01-01 UTC),
signature = first 6 bytes of SHA-256(key(32) + header(10, magic included) + payload
+ CRC(2) + link_id + timestamp). Replay rule per stream (sysid, compid, link_id): the
timestamp must strictly increase; a new stream is accepted only if at most 60 s
behind the receiver's latest timestamp (max of its clock and all accepted ones).

Why not pymavlink's check (2.4.50): ``MAVLink.check_signature`` stores the stream's
timestamp *before* comparing the signature, so one forged frame with a future
timestamp and a garbage signature locks the real sender out until that time. Here
the signature is compared first (``hmac.compare_digest``) and only an accepted frame
changes any state, so unauthenticated traffic can neither block a stream, raise the
receiver's latest timestamp nor grow the stream table.

The Verifier does not check the CRC (it needs no message table): the signature
covers the CRC bytes, and the decoder the accepted datagram goes to checks it.
Stdlib and runtime/files.py only (pymavlink stays in comms.mavlink_codec and
comms.mavlink_receiver).
"""
from __future__ import annotations

import hashlib
import hmac
import logging
import math
import os
import secrets
import stat
from collections import Counter
from pathlib import Path
from typing import Callable

from comms.mavlink_wire import CHECKSUM_LEN, HEADER_LEN, MAGIC_V2, crc_mcrf4xx
from runtime.errors import ConfigError
from runtime.files import SECRET_MAX_BYTES, read_file, write_new_secret

SIGNING_EPOCH_UNIX_S = 1420070400          # 2015-01-01T00:00:00Z
IFLAG_SIGNED = 0x01                        # MAVLINK_IFLAG_SIGNED
SIGNATURE_BLOCK_LEN = 13                   # link_id + timestamp + signature
KEY_LEN = 32                               # [bytes]
PASSPHRASE_BYTES = 24                      # a generated passphrase: 48 hex digits
TICKS_PER_S = 100_000                      # timestamp unit is 10 us
NEW_STREAM_WINDOW = 60 * TICKS_PER_S       # 6,000,000 ticks = 60 s
_TIMESTAMP_LIMIT = 1 << 48                 # 6-byte field
REASONS = ("unsigned", "malformed", "bad_signature", "replay", "stale")

_log = logging.getLogger(__name__)


def timestamp_now(wall_s: float) -> int:
    """Wall clock [s since 1970-01-01 UTC] -> signing timestamp [10 us since 2015-01-01 UTC].
    Floored; times before 2015 give 0."""
    return max(0, math.floor((wall_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


def _signature(key: bytes, signed_part: bytes) -> bytes:
    """First 6 bytes of SHA-256(key + frame up to and including the timestamp)."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_LEN:
        raise ValueError(f"signing key must be {KEY_LEN} bytes")
    return bytes(key)


class KeyFileError(ValueError):
    """A signing key file that cannot be used. The message names the file and the
    problem, never the key or passphrase."""


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key of a key file (UTF-8 text). Its first non-empty line, stripped
    of surrounding whitespace, is either 64 hex digits (the key itself) or a
    passphrase, whose key is sha256(passphrase as UTF-8), as MAVProxy's ``signing
    setup`` derives it (MAVProxy encodes ASCII; same bytes for ASCII passphrases).
    A file readable by group or others is logged as a warning, not refused. The file
    rules come first (runtime/files.py): a regular file of at most 4 KiB."""
    p = Path(path)
    try:
        raw = read_file(p, "key file", SECRET_MAX_BYTES)
        mode = p.stat().st_mode
    except ConfigError as exc:       # names the file and the rule
        raise KeyFileError(str(exc)) from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file ({exc.strerror or type(exc).__name__})") from None
    try:
        text = raw.decode("utf-8-sig")     # a leading BOM (some editors) is not key text
    except UnicodeDecodeError:
        raise KeyFileError(f"{p}: key file is not UTF-8 text") from None
    if any(ord(c) < 32 and c not in "\t\r\n" or ord(c) == 127 for c in text):
        raise KeyFileError(f"{p}: key file contains control characters (binary data?)")
    line = next((s.strip() for s in text.splitlines() if s.strip()), "")
    if not line:
        raise KeyFileError(f"{p}: key file is empty (expected 64 hex digits or a passphrase)")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        _log.warning("%s: signing key file is accessible by group/others (mode %o); "
                     "chmod 600 advised", p, stat.S_IMODE(mode))
    if len(line) == 2 * KEY_LEN and all(c in "0123456789abcdefABCDEF" for c in line):
        return bytes.fromhex(line)
    return hashlib.sha256(line.encode("utf-8")).digest()


def new_key_text() -> str:
    """A new random key file's text: 64 hex digits (32 bytes from ``secrets``), one line."""
    return secrets.token_hex(KEY_LEN) + "\n"


def new_passphrase_text() -> str:
    """A new random passphrase file's text, for a link a MAVProxy ground station signs:
    MAVProxy's ``signing key`` (and ``~/.mavproxy/signing.keys``) takes a passphrase only
    and uses sha256(passphrase as ASCII), as ``load_key`` does for it. 48 hex digits
    (24 bytes from ``secrets``): never 64, so never read as a key itself; one word, no
    character a shell or MAVProxy's command line treats specially."""
    return secrets.token_hex(PASSPHRASE_BYTES) + "\n"


def generate_key_file(path: str | os.PathLike) -> None:
    """Write a new random key (``new_key_text``) to ``path`` with mode 0o600. An
    existing file is never overwritten: FileExistsError."""
    write_new_secret(path, new_key_text())


class Signer:
    """Signs outgoing frames of one link. One Signer per (link, local component) so timestamps increase."""

    def __init__(self, key: bytes, link_id: int, clock: Callable[[], float]):
        """key: 32 bytes; link_id: 0..255; clock() -> wall time [s since 1970] (injected)."""
        self._key = _check_key(key)
        if not 0 <= link_id <= 255:
            raise ValueError("link_id must be 0..255")
        self.link_id = link_id
        self._clock = clock
        self.last_timestamp = -1   # [10 us since 2015], of the last signed frame

    def sign(self, frame: bytes, crc_extra: int) -> bytes:
        """The signed version of one complete unsigned MAVLink 2 frame (magic 0xFD,
        incompat 0, CRC valid for ``crc_extra``): incompat |= 0x01, CRC recomputed,
        then link_id + timestamp + signature. Timestamp [10 us] = max(last + 1,
        timestamp_now(clock())). ValueError for anything else (including a CRC that
        does not match ``crc_extra``, i.e. the wrong CRC_EXTRA for the message)."""
        n = len(frame)
        if n < HEADER_LEN + CHECKSUM_LEN or frame[0] != MAGIC_V2 or frame[2] != 0 \
                or n != HEADER_LEN + frame[1] + CHECKSUM_LEN:
            raise ValueError("not one unsigned MAVLink 2 frame")
        extra = bytes((crc_extra,))
        body_end = n - CHECKSUM_LEN
        if crc_mcrf4xx(bytes(frame[1:body_end]) + extra) != int.from_bytes(frame[body_end:], "little"):
            raise ValueError("frame CRC does not match crc_extra")
        ts = max(self.last_timestamp + 1, timestamp_now(self._clock()))
        if ts >= _TIMESTAMP_LIMIT:
            raise ValueError("signing timestamp exceeds 48 bits")
        out = bytearray(frame[:body_end])
        out[2] = IFLAG_SIGNED
        out += crc_mcrf4xx(bytes(out[1:]) + extra).to_bytes(2, "little")
        out.append(self.link_id)
        out += ts.to_bytes(6, "little")
        out += _signature(self._key, bytes(out))
        self.last_timestamp = ts
        return bytes(out)


class Verifier:
    """Checks incoming frames of one link: HMAC first, then the replay rule."""

    def __init__(self, key: bytes, clock: Callable[[], float], allow_unsigned: bool = False):
        """key: 32 bytes; clock() -> wall time [s since 1970] (injected); allow_unsigned:
        accept well-formed unsigned frames (a signed frame is always verified)."""
        self._key = _check_key(key)
        self._clock = clock
        self.allow_unsigned = allow_unsigned
        self._streams: dict[tuple[int, int, int], int] = {}   # (sys, comp, link) -> last ts
        self._max_accepted = 0      # [10 us since 2015]
        self.counters: Counter = Counter()   # "accepted" and each reason, one per check()

    def latest_timestamp(self) -> int:
        """Receiver's latest timestamp [10 us]: max of its clock and every accepted one."""
        return max(timestamp_now(self._clock()), self._max_accepted)

    def check(self, datagram: bytes) -> str | None:
        """None = accept; else the drop reason, one of REASONS. Never raises for any
        bytes; only an accepted frame changes state (besides ``counters``)."""
        reason = self._check(datagram)
        self.counters["accepted" if reason is None else reason] += 1
        return reason

    def _check(self, d: bytes) -> str | None:
        n = len(d)
        if n < HEADER_LEN + CHECKSUM_LEN or d[0] != MAGIC_V2 or d[2] & ~IFLAG_SIGNED:
            return "malformed"
        signed = d[2] & IFLAG_SIGNED
        if n != HEADER_LEN + d[1] + CHECKSUM_LEN + (SIGNATURE_BLOCK_LEN if signed else 0):
            return "malformed"      # truncated, padded, or several frames in one datagram
        if not signed:
            return None if self.allow_unsigned else "unsigned"
        d = bytes(d)
        if not hmac.compare_digest(_signature(self._key, d[:-6]), d[-6:]):
            return "bad_signature"
        # authenticated from here on: only now may the timestamp be trusted
        stream = (d[5], d[6], d[-13])
        ts = int.from_bytes(d[-12:-6], "little")
        last = self._streams.get(stream)
        if last is not None:
            if ts <= last:
                return "replay"
        elif self.latest_timestamp() - ts > NEW_STREAM_WINDOW:
            return "stale"
        self._streams[stream] = ts
        self._max_accepted = max(self._max_accepted, ts)
        return None

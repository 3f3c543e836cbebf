"""MAVLink 2 signing (comms/mavlink_signing.py) against pymavlink 2.4.50, both ways,
plus the forged-future-timestamp lock-out that pymavlink's own check falls for."""
from __future__ import annotations

import hashlib
import logging
import os
import random
import stat

import pytest
from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_signing import (NEW_STREAM_WINDOW, REASONS, SIGNING_EPOCH_UNIX_S,
                                   KeyFileError, Signer, Verifier, generate_key_file,
                                   load_key, timestamp_now)
from comms.mavlink_wire import Layout, crc_mcrf4xx

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
T0_TICKS = 300_000 * 100_000                 # whole seconds: exact in floating point
T0 = SIGNING_EPOCH_UNIX_S + T0_TICKS / 100_000  # wall time [s since 1970], mid-2024
HOUR = 3600 * 100_000                        # [10 us]
SYS, COMP, LINK = 7, 191, 3


class Clock:
    """Injected wall clock [s since 1970]."""

    def __init__(self, t: float = T0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def mav(sysid: int = SYS, compid: int = COMP, key: bytes | None = None, link_id: int = LINK,
        ticks: int = T0_TICKS, sign: bool = True) -> _mav.MAVLink:
    """A pymavlink MAVLink object, with signing set up as mavutil.setup_signing does."""
    m = _mav.MAVLink(None, sysid, compid)
    m.robust_parsing = True
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = link_id
        m.signing.timestamp = ticks
        m.signing.sign_outgoing = sign
    return m


def messages(m: _mav.MAVLink):
    """Three message types of the link, encoded (not packed) by pymavlink."""
    return [
        m.heartbeat_encode(_mav.MAV_TYPE_SURFACE_BOAT, _mav.MAV_AUTOPILOT_GENERIC, 0, 4, 3),
        m.command_long_encode(1, 1, _mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        m.set_position_target_local_ned_encode(123456, 1, 1, _mav.MAV_FRAME_BODY_NED, 1511,
                                               0, 0, 0, 1.25, -0.5, 0, 0, 0, 0, 0, 0.125),
    ]


def unsigned_frames(sysid=SYS, compid=COMP):
    m = mav(sysid, compid)
    return [(msg.pack(m), msg.crc_extra) for msg in messages(m)]


def pym_signed(key=KEY, ticks=T0_TICKS, link_id=LINK, sysid=SYS, compid=COMP, n=3):
    m = mav(sysid, compid, key, link_id, ticks)
    return [msg.pack(m) for msg in messages(m)][:n]


def forge(frame: bytes, ticks: int, sig: bytes) -> bytes:
    """frame with its timestamp and signature replaced (CRC still valid: it does not cover them)."""
    return frame[:-12] + ticks.to_bytes(6, "little") + sig


def fix_crc(frame: bytes, crc_extra: int) -> bytes:
    body = frame[:-15]
    return body + crc_mcrf4xx(body[1:] + bytes((crc_extra,))).to_bytes(2, "little") + frame[-13:]


# --- Signer -> pymavlink ----------------------------------------------------------------

def test_timestamp_now_units():
    assert timestamp_now(SIGNING_EPOCH_UNIX_S) == 0
    assert timestamp_now(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000
    assert timestamp_now(SIGNING_EPOCH_UNIX_S + 0.000019) == 1    # floored, 10 us units
    assert timestamp_now(0.0) == 0                                  # before 2015: clamped


def test_signer_output_is_byte_identical_to_pymavlink_signing():
    signer = Signer(KEY, LINK, Clock())
    ours = [signer.sign(f, extra) for f, extra in unsigned_frames()]
    # pymavlink's sender starts at T0_TICKS and adds 1 per frame, exactly our rule
    assert ours == pym_signed()


def test_pymavlink_with_signing_accepts_and_decodes_signer_output():
    signer = Signer(KEY, LINK, Clock())
    rx = mav(1, 1, KEY, link_id=0, ticks=T0_TICKS, sign=False)
    sent = messages(mav())
    for msg, (frame, extra) in zip(sent, unsigned_frames()):
        got = rx.parse_buffer(signer.sign(frame, extra))
        assert [g.get_type() for g in got] == [msg.get_type()]
        assert got[0].to_dict() == msg.to_dict()
        assert got[0].get_signed() and got[0].get_link_id() == LINK
        assert (got[0].get_srcSystem(), got[0].get_srcComponent()) == (SYS, COMP)
    s = rx.signing
    assert (s.goodsig_count, s.badsig_count, s.reject_count, s.sig_count) == (3, 0, 0, 3)


def test_signer_signs_mavlink_wire_frames():
    cls = _mav.MAVLink_heartbeat_message
    frame = Layout(cls.id, cls.crc_extra, cls.unpacker.format).frame(0, SYS, COMP, 4, 11, 0, 0, 3, 3)
    rx = mav(1, 1, KEY, sign=False)
    got = rx.parse_buffer(Signer(KEY, LINK, Clock()).sign(frame, cls.crc_extra))
    assert got[0].get_type() == "HEARTBEAT" and got[0].custom_mode == 4 and got[0].get_signed()
    assert rx.signing.badsig_count == 0


def test_signer_timestamps_strictly_increase_when_clock_stalls_or_goes_back():
    clock = Clock()
    signer = Signer(KEY, LINK, clock)
    frame, extra = unsigned_frames()[0]
    stamps = []
    for t in (T0, T0, T0 - 5.0, T0 - 5.0, T0 + 1.0, T0 + 0.5, T0 + 0.5):
        clock.t = t
        stamps.append(int.from_bytes(signer.sign(frame, extra)[-12:-6], "little"))
    s1 = T0_TICKS + 100_000
    assert stamps == [T0_TICKS, T0_TICKS + 1, T0_TICKS + 2, T0_TICKS + 3, s1, s1 + 1, s1 + 2]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_signer_rejects_what_is_not_one_unsigned_v2_frame():
    signer = Signer(KEY, LINK, Clock())
    frame, extra = unsigned_frames()[0]
    bad = [b"", frame[:-1], frame + b"\x00", frame + frame, signer.sign(frame, extra),
           _mav.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(mav(), force_mavlink1=True)]
    for f in bad:
        with pytest.raises(ValueError):
            signer.sign(f, extra)
    with pytest.raises(ValueError, match="crc_extra"):
        signer.sign(frame, (extra + 1) % 256)
    with pytest.raises(ValueError):
        Signer(KEY[:31], LINK, Clock())
    with pytest.raises(ValueError):
        Signer(KEY, 256, Clock())


# --- pymavlink -> Verifier --------------------------------------------------------------

def test_verifier_accepts_pymavlink_signed_frames():
    v = Verifier(KEY, Clock())
    frames = pym_signed() + pym_signed(sysid=2, compid=1, link_id=0)
    assert [v.check(f) for f in frames] == [None] * 6
    assert v.counters == {"accepted": 6}


def test_verifier_rejects_other_key_and_unsigned():
    assert Verifier(OTHER_KEY, Clock()).check(pym_signed()[0]) == "bad_signature"
    frame = unsigned_frames()[0][0]
    v = Verifier(KEY, Clock())
    assert v.check(frame) == "unsigned"
    lax = Verifier(KEY, Clock(), allow_unsigned=True)
    assert lax.check(frame) is None
    # unlike pymavlink's allow_unsigned_callback, a bad signature is never waved through
    assert lax.check(pym_signed(key=OTHER_KEY)[0]) == "bad_signature"
    assert lax.counters == {"accepted": 1, "bad_signature": 1}


def test_verifier_replay():
    v = Verifier(KEY, Clock())
    a, b, _ = pym_signed()
    assert v.check(b) is None
    assert v.check(b) == "replay"                   # same frame again
    assert v.check(a) == "replay"                   # older timestamp, same stream
    assert v.check(pym_signed(link_id=LINK + 1)[1]) is None   # same ts, other link: other stream
    assert v.check(pym_signed(compid=COMP + 1)[1]) is None    # other component: other stream
    assert v.counters == {"accepted": 3, "replay": 2}


def test_verifier_rejects_tampering():
    frame = pym_signed()[2]
    extra = _mav.MAVLink_set_position_target_local_ned_message.crc_extra
    flip = lambda f, i: f[:i] + bytes((f[i] ^ 0x10,)) + f[i + 1:]
    payload_flip = flip(frame, 20)
    assert Verifier(KEY, Clock()).check(payload_flip) == "bad_signature"
    assert Verifier(KEY, Clock()).check(fix_crc(payload_flip, extra)) == "bad_signature"
    for i in (5, 6, 7, len(frame) - 13, len(frame) - 8, len(frame) - 1):  # sys, comp, id, link, ts, sig
        assert Verifier(KEY, Clock()).check(flip(frame, i)) == "bad_signature", i
    assert Verifier(KEY, Clock()).check(fix_crc(frame, extra)) is None      # fix_crc is a no-op


def test_verifier_malformed():
    frame = pym_signed()[0]
    v = Verifier(KEY, Clock())
    cases = [b"", b"\xfd", frame[:-1], frame[:12], frame + b"\x00", frame + frame,
             frame + unsigned_frames()[0][0], b"\xfe" + frame[1:],
             frame[:2] + b"\x03" + frame[3:],                              # unknown incompat flag
             _mav.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(mav(), force_mavlink1=True)]
    cases += [frame[:n] for n in range(len(frame))]
    assert [v.check(c) for c in cases] == ["malformed"] * len(cases)
    assert v.check(frame) is None


def test_verifier_fuzz_never_raises_and_rejected_input_changes_nothing():
    rng = random.Random(20240611)
    frames = pym_signed()
    v = Verifier(KEY, Clock(), allow_unsigned=False)
    n = 0
    for _ in range(300):
        data = rng.randbytes(rng.randrange(0, 80))
        if rng.random() < 0.5 and data:
            data = b"\xfd" + data[1:]
        assert v.check(data) in REASONS
        n += 1
    for _ in range(300):
        f = bytearray(rng.choice(frames))
        for _ in range(rng.randrange(1, 4)):
            op = rng.randrange(4)
            if op == 0:
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            elif op == 1:
                del f[rng.randrange(len(f)):]
            elif op == 2:
                f += rng.randbytes(rng.randrange(1, 20))
            else:
                i = rng.randrange(len(f))
                f[i:i] = rng.randbytes(1)
            if not f:
                f = bytearray(b"\xfd")
        if bytes(f) not in frames:
            assert v.check(bytes(f)) in REASONS
            n += 1
    assert v.counters["accepted"] == 0 and sum(v.counters.values()) == n
    assert [v.check(f) for f in frames] == [None, None, None]     # state untouched by the junk


# --- the lock-out trap --------------------------------------------------------------------

def _forged_future(frame: bytes) -> bytes:
    sig = random.Random(7).randbytes(6)
    assert sig != frame[-6:]
    return forge(frame, T0_TICKS + HOUR, sig)


def test_forged_future_timestamp_does_not_lock_out_real_sender():
    a, b, c = pym_signed()
    v = Verifier(KEY, Clock())
    assert v.check(a) is None
    assert v.check(_forged_future(a)) == "bad_signature"
    assert v.check(b) is None and v.check(c) is None
    # and a forged first frame of a stream neither claims it nor raises the receiver's time
    v2 = Verifier(KEY, Clock())
    assert v2.check(_forged_future(a)) == "bad_signature"
    assert v2.check(a) is None
    behind = pym_signed(compid=COMP + 1, ticks=T0_TICKS - NEW_STREAM_WINDOW + 10)[0]
    assert v2.check(behind) is None


def test_characterise_pymavlink_2_4_50_is_locked_out_by_forged_future_timestamp():
    """pymavlink's MAVLink.check_signature stores the stream timestamp before it compares
    the signature (true of 2.4.50): after one forged frame every genuine frame with an
    earlier timestamp is refused until the sender's clock passes the forged one."""
    a, b, c = pym_signed()
    rx = mav(1, 1, KEY, sign=False)
    assert rx.parse_buffer(a)[0].get_type() == "HEARTBEAT"
    forged = _forged_future(a)
    assert rx.parse_buffer(forged)[0].get_type() == "BAD_DATA"
    assert rx.signing.stream_timestamps[(LINK, SYS, COMP)] == T0_TICKS + HOUR   # recorded anyway
    got = rx.parse_buffer(b) + rx.parse_buffer(c)
    assert [g.get_type() for g in got] == ["BAD_DATA", "BAD_DATA"]              # real sender locked out
    assert "Invalid signature" in got[0].reason
    assert (rx.signing.goodsig_count, rx.signing.badsig_count) == (1, 3)
    late = pym_signed(ticks=T0_TICKS + HOUR + 1)[0]                              # an hour later
    assert rx.parse_buffer(late)[0].get_type() == "HEARTBEAT"


def test_pymavlink_parser_without_signing_decodes_signed_frames_unverified():
    """MAVLink(None), robust_parsing, no signing set up: a correctly signed frame is decoded
    (get_signed() is False: nothing was checked). So is one with a garbage signature, hence
    Verifier.check must come first."""
    a, b, c = Signer(KEY, LINK, Clock()).sign(*unsigned_frames()[0]), *pym_signed()[1:]
    rx = mav(1, 1)
    got = rx.parse_buffer(a) + rx.parse_buffer(b) + rx.parse_buffer(c)
    assert [g.get_type() for g in got] == ["HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"]
    assert got[0].custom_mode == 4 and not got[0].get_signed()
    forged = rx.parse_buffer(_forged_future(a))
    assert forged[0].get_type() == "HEARTBEAT"
    assert rx.total_receive_errors == 0 and rx.signing.sig_count == 4


# --- new streams: the 60 s window -------------------------------------------------------

def test_new_stream_window():
    v = Verifier(KEY, Clock())
    sec = 100_000
    assert v.check(pym_signed(compid=1, ticks=T0_TICKS - 61 * sec)[0]) == "stale"
    assert v.check(pym_signed(compid=2, ticks=T0_TICKS - 59 * sec)[0]) is None
    assert v.check(pym_signed(compid=3, ticks=T0_TICKS - NEW_STREAM_WINDOW)[0]) is None
    assert v.check(pym_signed(compid=1, ticks=T0_TICKS)[0]) is None   # stale left no state
    # an accepted timestamp ahead of the clock raises the receiver's latest timestamp
    assert v.check(pym_signed(compid=4, ticks=T0_TICKS + 120 * sec)[0]) is None
    assert v.latest_timestamp() == T0_TICKS + 120 * sec
    assert v.check(pym_signed(compid=5, ticks=T0_TICKS)[0]) == "stale"
    assert v.counters == {"accepted": 4, "stale": 2}


# --- key files --------------------------------------------------------------------------

def test_load_key_hex_and_passphrase(tmp_path):
    hexkey = tmp_path / "hex.key"
    hexkey.write_text("\n  \n" + KEY.hex().upper() + "  \nignored\n")
    assert load_key(hexkey) == KEY
    bom = tmp_path / "bom.key"
    bom.write_bytes(b"\xef\xbb\xbf" + KEY.hex().encode() + b"\r\n")
    assert load_key(bom) == KEY
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    key = load_key(phrase)
    mavproxy = hashlib.new("sha256")          # MAVProxy signing.passphrase_to_key
    mavproxy.update("correct horse battery staple".encode("ascii"))
    assert key == mavproxy.digest()
    # pymavlink given that digest signs frames our Verifier (loaded from the file) accepts
    assert Verifier(key, Clock()).check(pym_signed(key=hashlib.sha256(b"correct horse battery staple").digest())[0]) is None
    near_hex = tmp_path / "near.key"
    near_hex.write_text(KEY.hex()[:-1] + "\n")          # 63 digits: a passphrase
    assert load_key(near_hex) == hashlib.sha256(KEY.hex()[:-1].encode()).digest()


@pytest.mark.parametrize("content,what", [
    (None, "not found"), (b"", "empty"), (b"\n \n\t\n", "empty"),
    (b"\xff\xfe\x00hunter2-secret", "not UTF-8"), (b"hunter2-secret\x00\x01\x02", "control"),
    (random.Random(3).randbytes(256), "key file"),
])
def test_load_key_errors_name_file_not_secret(tmp_path, content, what):
    path = tmp_path / "bad.key"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(KeyFileError) as err:
        load_key(path)
    msg = str(err.value)
    assert isinstance(err.value, ValueError)
    assert str(path) in msg and what in msg
    assert "hunter2" not in msg and err.value.__cause__ is None


def test_load_key_directory_and_permission_warning(tmp_path, caplog):
    with pytest.raises(KeyFileError, match="is a directory, not a regular file"):
        load_key(tmp_path)
    path = tmp_path / "open.key"
    path.write_text(KEY.hex())
    os.chmod(path, 0o644)
    with caplog.at_level(logging.WARNING, logger="comms.mavlink_signing"):
        assert load_key(path) == KEY
    assert "group/others" in caplog.text and KEY.hex() not in caplog.text


def test_generate_key_file(tmp_path, caplog):
    path = tmp_path / "link.key"
    generate_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert len(text.strip()) == 64 and int(text, 16) >= 0
    with caplog.at_level(logging.WARNING):
        key = load_key(path)
    assert key == bytes.fromhex(text.strip()) and not caplog.text
    with pytest.raises(FileExistsError):
        generate_key_file(path)
    assert path.read_text() == text
    other = tmp_path / "other.key"
    generate_key_file(other)
    assert load_key(other) != key

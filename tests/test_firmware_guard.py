"""sil.vehicle.firmware.setpoint_guard: drop reasons, their order, hostile values, no lock-out."""
import math

import pytest

from sil.vehicle.firmware.setpoint_guard import REASONS, Envelope, setpoint_drop_reason

ENV = Envelope(u_max_mps=2.0, r_max_rps=0.5, max_ahead_s=0.5, max_age_s=1.0)
NOW = 100.0
FORGED_STAMP_S = 0xFFFFFFFF / 1000.0     # 4294967.295 s


def reason(t, u=1.0, r=0.1, now=NOW, last=99.0, env=ENV):
    return setpoint_drop_reason(t, u, r, now, last, env)


@pytest.mark.parametrize("t, u, r, last, expected", [
    (100.0, 1.0, 0.1, 99.0, None),
    (100.0, 2.0, -0.5, 99.0, None),               # on the envelope edge
    (100.5, 1.0, 0.1, 99.0, None),                # as far ahead as allowed
    (99.0, 1.0, 0.1, None, None),                 # as old as allowed, first setpoint
    (100.0, 1.0, 0.1, None, None),
    (math.nan, 1.0, 0.1, 99.0, "non_finite"),
    (100.0, math.nan, 0.1, 99.0, "non_finite"),
    (100.0, 1.0, math.nan, 99.0, "non_finite"),
    (math.inf, 1.0, 0.1, 99.0, "non_finite"),
    (-math.inf, 1.0, 0.1, 99.0, "non_finite"),
    (100.0, math.inf, 0.1, 99.0, "non_finite"),
    (100.0, 1.0, -math.inf, 99.0, "non_finite"),
    (100.0, 1e30, 0.1, 99.0, "envelope"),
    (100.0, -1e30, 0.1, 99.0, "envelope"),
    (100.0, 1.0, 1e30, 99.0, "envelope"),
    (100.0, 2.0001, 0.1, 99.0, "envelope"),
    (100.0, 1.0, -0.5001, 99.0, "envelope"),
    (100.5001, 1.0, 0.1, 99.0, "future"),
    (NOW + 10.0, 1.0, 0.1, 99.0, "future"),
    (FORGED_STAMP_S, 1.0, 0.1, 99.0, "future"),
    (1e30, 1.0, 0.1, 99.0, "future"),
    (99.0, 1.0, 0.1, 99.0, "duplicate"),
    (99.5, 1.0, 0.1, 99.8, "old"),
    (98.9, 1.0, 0.1, None, "stale"),
    (98.9, 1.0, 0.1, 98.0, "stale"),
    (-1e30, 1.0, 0.1, None, "stale"),
])
def test_each_reason(t, u, r, last, expected):
    assert reason(t, u, r, last=last) == expected


@pytest.mark.parametrize("args, expected", [
    ((math.nan, 1e30, 0.1, 99.0), "non_finite"),    # non_finite before envelope
    ((1e30, 1e30, 0.1, 99.0), "envelope"),          # envelope before future
    ((200.0, 1.0, 0.1, 200.0), "future"),           # future before duplicate
    ((50.0, 1.0, 0.1, 50.0), "duplicate"),          # duplicate before stale
    ((50.0, 1.0, 0.1, 60.0), "old"),                # old before stale
])
def test_reason_order(args, expected):
    t, u, r, last = args
    assert reason(t, u, r, last=last) == expected


def test_reasons_listed():
    assert REASONS == ("non_finite", "envelope", "future", "duplicate", "old", "stale")


def run(frames, env=ENV):
    """A vehicle's receive loop: (now, stamp, u, r) -> reasons; last advances on accept only."""
    last, out = None, []
    for now, stamp, u, r in frames:
        why = setpoint_drop_reason(stamp, u, r, now, last, env)
        if why is None:
            last = stamp
        out.append(why)
    return out


@pytest.mark.parametrize("forged_stamp", [FORGED_STAMP_S, "now+10"])
def test_forged_future_frame_cannot_lock_out_the_genuine_sender(forged_stamp):
    genuine = [(0.1 * k, 0.1 * k - 0.02, 1.0, 0.05) for k in range(1, 50)]
    frames = list(genuine)
    stamp = 1.0 + 10.0 if forged_stamp == "now+10" else forged_stamp
    frames.insert(10, (1.0, stamp, 1.0, 0.05))        # forged, between genuine frames
    reasons = run(frames)
    assert reasons[10] == "future"
    assert reasons[:10] + reasons[11:] == [None] * len(genuine)
    assert reasons[:10] + reasons[11:] == run(genuine)


def test_rejected_frames_of_every_kind_never_change_later_decisions():
    genuine = [(0.1 * k, 0.1 * k, 1.0, 0.05) for k in range(1, 30)]
    hostile = [(math.nan, 1.0, 0.1), (1.0, 1e30, 0.1), (FORGED_STAMP_S, 1.0, 0.1),
               (1.0, 1.0, -math.inf), (-5.0, 1.0, 0.1)]
    frames = list(genuine)
    for i, (stamp, u, r) in enumerate(hostile):
        frames.insert(3 + 4 * i, (genuine[2 + 3 * i][0], stamp, u, r))
    reasons = run(frames)
    assert [x for x in reasons if x is not None] == ["non_finite", "envelope", "future",
                                                     "non_finite", "old"]
    assert reasons.count(None) == len(genuine)


def test_guard_is_stateless():
    args = (100.0, 1.0, 0.1, NOW, 99.0, ENV)
    first = setpoint_drop_reason(*args)
    setpoint_drop_reason(FORGED_STAMP_S, 1.0, 0.1, NOW, 99.0, ENV)
    assert setpoint_drop_reason(*args) == first is None


@pytest.mark.parametrize("field", ["u_max_mps", "r_max_rps", "max_ahead_s", "max_age_s"])
@pytest.mark.parametrize("value", [-1.0, math.nan])
def test_envelope_validation(field, value):
    kwargs = dict(u_max_mps=2.0, r_max_rps=0.5, max_ahead_s=0.5, max_age_s=1.0)
    kwargs[field] = value
    with pytest.raises(ValueError):
        Envelope(**kwargs)

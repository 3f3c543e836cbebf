"""Implausible measurements and gamma messages are dropped and counted,
never fed to the observer or the coordinator, and never latched."""
from __future__ import annotations

import pytest

from autopilot.plausibility import measurement_drop_reason
from comms.messages import ACK, STATE, GammaMessage, InboxFilter
from runtime.signals import Measurement

DT = 100_000
GOOD = Measurement(10 * DT, 5.0, 3.0, 0.2, 1.2, 0.01)


@pytest.mark.parametrize("m,reason", [
    (GOOD._replace(x_m=float("nan")), "non_finite"),
    (GOOD._replace(t_us=11 * DT, x_m=1e30, y_m=1e30), "envelope"),
    (GOOD._replace(t_us=11 * DT, surge_mps=-1.7e28), "envelope"),
    (GOOD._replace(t_us=11 * DT, yaw_rate_rps=50.0), "envelope"),
    (GOOD._replace(t_us=5200 * DT), "tick"),          # stamped at the end of the run
    (GOOD._replace(t_us=9 * DT), "tick"),             # older than the last one used
    (GOOD._replace(t_us=11 * DT, x_m=500.0), "jump"), # 495 m in 0.1 s
])
def test_bad_measurements_are_dropped(m, reason):
    assert measurement_drop_reason(m, DT, GOOD, max_tick=21) == reason


def test_a_plausible_measurement_passes_and_a_dropped_one_changes_nothing():
    nxt = GOOD._replace(t_us=11 * DT, x_m=5.12)
    assert measurement_drop_reason(nxt, DT, GOOD, max_tick=21) is None
    # the caller keeps ``last`` = GOOD after a drop: the next genuine one still passes
    assert measurement_drop_reason(GOOD._replace(t_us=5200 * DT), DT, GOOD, 21) == "tick"
    assert measurement_drop_reason(nxt, DT, GOOD, max_tick=21) is None


def _filter():
    return InboxFilter(2, [1, 3], gamma0={1: 0.0, 3: 0.0}, max_gamma_rate=10.0)


def test_forged_gamma_messages_cannot_shadow_genuine_ones():
    f = _filter()
    assert f.accept(GammaMessage(1, 1, 0.1, 0.1, STATE), now_s=0.1)
    forged = [GammaMessage(1, 2**32 - 1, 0.2, 0.2, STATE),        # seq far ahead
              GammaMessage(1, 2, 0.2, 300.0, STATE),              # gamma + 300 m
              GammaMessage(1, 3, 1e6, 0.2, STATE),                # stamp in the future
              GammaMessage(1, 4, 41.0, 0.2, ACK)]
    for msg in forged:
        assert not f.accept(msg, now_s=0.2)
    assert dict(f.dropped) == {"seq_jump": 1, "gamma_jump": 1, "future_stamp": 2}
    for seq in range(2, 12):                                      # genuine ones go on
        assert f.accept(GammaMessage(1, seq, 0.1 * seq, 0.12 * seq, STATE), now_s=0.1 * seq)
    assert f.accepted == 11


def test_genuine_gaps_and_fast_targets_pass():
    f = _filter()
    assert f.accept(GammaMessage(3, 150, 30.0, 100.0, STATE), now_s=30.0)   # 30 s of losses
    assert f.accept(GammaMessage(3, 151, 30.1, 100.9, STATE), now_s=30.1)   # 9 m/s

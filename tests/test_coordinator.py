"""autopilot.core.coordinator: estimation blocks (eq. 14), event/periodic/continuous modes."""
import pytest

from autopilot.core.coordinator import CoordinationParams, Coordinator, EstimatorBlock
from autopilot.core.paths import ConstantSpeed

NB = {1: (2, 3), 2: (1,), 3: (1,)}          # the paper's star: 1 talks to 2 and 3
G0 = {1: 0.0, 2: 0.0, 3: 0.0}
SP = ConstantSpeed(1.0)
DT = 0.1


def make(own, mode="event", k_xi=0.05, eps=1.0, estimator="per_link", period=1, g0=G0):
    return Coordinator(own, NB, CoordinationParams(mode, k_xi, eps, estimator, period), SP, g0)


@pytest.mark.parametrize("mode, estimator", [("bogus", "per_link"), ("event", "bogus")])
def test_params_validated(mode, estimator):
    with pytest.raises(ValueError):
        CoordinationParams(mode, 0.05, 1.0, estimator)


def test_block_advance_is_eq14_euler():
    b = EstimatorBlock((1, 2), [[1.0, -1.0], [-1.0, 1.0]], {1: 2.0, 2: 0.0})
    b.advance(SP, 0.1, 0.5)
    assert b.estimate(1) == pytest.approx(2.0 + 0.5 * (1.0 - 0.1 * 2.0))
    assert b.estimate(2) == pytest.approx(0.0 + 0.5 * (1.0 + 0.1 * 2.0))
    b.reset(2, 7.0)
    assert b.estimate(2) == 7.0 and b.estimate(1) == pytest.approx(2.4)


def test_query_does_not_change_state():
    c = make(2)
    for _ in range(5):
        c.advance(DT)
    before = [list(b.gamma_hat) for b in c._unique_blocks]
    gamma = 5.0                                   # far from the estimate (0.5)
    assert c.broadcast_due(gamma, 5) is True
    assert c.broadcast_due(gamma, 5) is True      # asking twice: same answer
    assert [list(b.gamma_hat) for b in c._unique_blocks] == before
    assert c.own_estimate_error(gamma) == pytest.approx(4.5)
    c.commit_broadcast(gamma)
    assert c.broadcast_due(gamma, 5) is False
    assert all(b.estimate(2) == gamma for b in c._unique_blocks)


@pytest.mark.parametrize("estimator", ["per_link", "fleet"])
def test_commit_resets_own_estimate_in_every_block(estimator):
    c = make(1, estimator=estimator)
    c.advance(1.0)
    c.commit_broadcast(3.5)
    assert all(b.estimate(1) == 3.5 for b in c._unique_blocks)
    assert c.own_estimate_error(3.5) == 0.0
    assert len(c._unique_blocks) == (2 if estimator == "per_link" else 1)


def run_fleet(mode, estimator="per_link", T=60.0, period=1, speeds=None):
    """Three coordinators, scripted gammas; a broadcast reaches the vehicles that hear it."""
    speeds = speeds or {1: 1.0, 2: 1.12, 3: 0.93}
    cs = {i: make(i, mode, estimator=estimator, period=period) for i in NB}
    sent = {i: [] for i in NB}
    for tick in range(1, round(T / DT) + 1):
        for c in cs.values():
            c.advance(DT)
        gam = {i: speeds[i] * tick * DT for i in NB}
        for i, c in cs.items():
            if c.broadcast_due(gam[i], tick):
                c.commit_broadcast(gam[i])
                sent[i].append(tick)
                for j, other in cs.items():
                    if other.hears(i):
                        other.on_gamma(i, gam[i])
        yield tick, gam, cs, sent


def test_per_link_blocks_of_both_ends_stay_exactly_equal():
    for _, _, cs, sent in run_fleet("event"):
        for i, j in [(1, 2), (1, 3)]:
            a, b = cs[i].blocks[j], cs[j].blocks[i]
            assert a.estimate(i) == b.estimate(i) and a.estimate(j) == b.estimate(j)
    assert all(len(s) > 0 for s in sent.values())


def test_fleet_blocks_stay_exactly_equal_when_all_hear_all():
    for _, _, cs, _ in run_fleet("event", estimator="fleet"):
        ref = cs[1].blocks[2].gamma_hat
        assert cs[2].blocks[1].gamma_hat == ref and cs[3].blocks[1].gamma_hat == ref


def test_event_trigger_bounds_estimation_error():
    for _, gam, cs, _ in run_fleet("event"):
        for i, c in cs.items():
            assert c.own_estimate_error(gam[i]) < 1.0   # eps^2: reset as soon as it is reached


def test_event_rate_is_drift_over_epsilon():
    """Own gamma drifts at 0.1 m/s from its estimate, eps^2 = 1 m: ~one broadcast per 10 s."""
    c = make(2, k_xi=0.0)
    times = []
    for tick in range(1, 1001):
        c.advance(DT)
        gamma = 1.1 * tick * DT
        if c.broadcast_due(gamma, tick):
            c.commit_broadcast(gamma)
            times.append(tick * DT)
    assert 9 <= len(times) <= 10
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert all(9.9 <= g <= 10.3 for g in gaps) and 9.9 <= times[0] <= 10.1


@pytest.mark.parametrize("period", [1, 5, 10])
def test_periodic_mode_broadcasts_every_period(period):
    c = make(2, "periodic", period=period)
    due = [t for t in range(0, 50) if c.broadcast_due(0.0, t)]
    assert due == list(range(0, 50, period))


def test_continuous_mode_always_due_and_uses_latest_values():
    c = make(1, "continuous", k_xi=0.1)
    assert c.broadcast_due(0.0, 3) and c.broadcast_due(0.0, 4)
    c.on_gamma(2, 7.0)
    c.on_gamma(3, 1.0)
    for _ in range(100):
        c.advance(DT)                 # no estimator runs: values stay what was received
    assert c.neighbour_values() == [7.0, 1.0]
    assert c.correction(2.0) == pytest.approx(-0.1 * (2.0 - 4.0))


def test_event_mode_uses_estimates_not_latest():
    c = make(1, "event", k_xi=0.0)
    c.on_gamma(2, 7.0)
    for _ in range(10):
        c.advance(DT)                 # estimates move at v_bar = 1 m/s for 1 s
    assert c.neighbour_values() == pytest.approx([8.0, 1.0])
    assert c.correction(4.5) == pytest.approx(0.0)


def test_event_correction_is_eq15():
    c = make(1, "event", k_xi=0.2, g0={1: 0.0, 2: 4.0, 3: -1.0})
    assert c.correction(3.0) == pytest.approx(-0.2 * (3.0 - 1.5))


def test_per_link_hears_only_neighbours():
    c2 = make(2)
    assert c2.hears(1) and not c2.hears(3) and not c2.hears(2)
    c2.on_gamma(3, 99.0)                        # a stray message changes nothing
    assert all(99.0 not in b.gamma_hat for b in c2._unique_blocks)


def test_fleet_estimator_hears_non_neighbours():
    c2 = make(2, estimator="fleet")
    assert c2.hears(1) and c2.hears(3) and not c2.hears(2)
    c2.on_gamma(3, 6.0)
    assert c2.blocks[1].estimate(3) == 6.0
    # the control law still uses only the neighbour's estimate
    assert c2.correction(0.0) == pytest.approx(0.0)
    c2.advance(DT)
    # but the fleet's L couples 1 to 3: vehicle 1's estimate is pulled up by 3
    assert c2.blocks[1].estimate(1) > 1.0 * DT


@pytest.mark.parametrize("mode", ["event", "continuous"])
def test_a_lost_neighbour_drops_out_of_eq15_and_rejoins_with_its_next_gamma(mode):
    c = make(1, mode=mode)
    c.on_gamma(2, 10.0)
    c.on_gamma(3, 0.0)
    both = c.correction(0.0)                   # -k_xi (0 - (10 + 0) / 2)
    c.lose(2)
    assert c.correction(0.0) == pytest.approx(0.0)          # only 3, at 0: no correction
    assert both == pytest.approx(0.05 * 5.0)
    c.lose(3)
    assert c.correction(4.0) == 0.0                          # nobody left: follow v_bar
    c.on_gamma(2, 10.0)                                      # heard again: rejoins
    assert c.correction(0.0) == pytest.approx(0.05 * 10.0)
    c.lose(99)                                               # not a neighbour: ignored
    assert c.lost == {3}

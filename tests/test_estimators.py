"""The neighbour estimators (coordination.estimator) on fleets of pure-core coordinators:
both ends of every link stay equal, and the coordination error of eq. (15) converges.

No plant: gamma_i follows eq. (7), gamma_dot = v_bar_d + v_tilde_d (Strategy I, no
path-following error), so only the estimation blocks decide how far xi gets.
"""
from __future__ import annotations

from typing import get_args

import numpy as np
import pytest

from autopilot.core.coordination import (LINK_BLOCKS, link_block_rows, normalized_laplacian)
from autopilot.core.coordinator import ESTIMATORS, CoordinationParams, Coordinator
from autopilot.core.paths import ConstantSpeed
from conftest import deliver_due
from runtime.config_control import CoordinationCfg

V = 1.25
SP = ConstantSpeed(V)
DT = 0.1
K_XI = 0.05


def topology(name: str) -> dict[int, tuple[int, ...]]:
    n, kind = int(name[-1]), name[:-1]
    edges = {"star": [(1, k) for k in range(2, n + 1)],
             "chain": [(k, k + 1) for k in range(1, n)],
             "ring": [(k, k + 1) for k in range(1, n)] + [(1, n)]}[kind]
    nb = {i: set() for i in range(1, n + 1)}
    for a, b in edges:
        nb[a].add(b)
        nb[b].add(a)
    return {i: tuple(sorted(s)) for i, s in nb.items()}


TOPOLOGIES = ("star3", "chain5", "ring8")


def blocks_equal(cs) -> bool:
    """Every link's two copies hold the same numbers (exactly), member by member."""
    for i, c in cs.items():
        for j in c.neighbours:
            a, b = c.blocks[j], cs[j].blocks[i]
            if (a.estimate(i), a.estimate(j)) != (b.estimate(i), b.estimate(j)):
                return False
    return True


# ---- the blocks' matrices ---------------------------------------------------------

@pytest.mark.parametrize("name", TOPOLOGIES + ("star5", "chain2"))
@pytest.mark.parametrize("kind", LINK_BLOCKS)
def test_block_rows_predict_a_coordinated_fleet_exactly(kind, name):
    """M 1 = 0: estimates in agreement move at v_bar_d, as eq. (15) makes the real ones."""
    nb = topology(name)
    for a in nb:
        for b in nb[a]:
            m = np.array(link_block_rows(kind, a, b, nb))
            assert m @ np.ones(2) == pytest.approx(np.zeros(2), abs=0.0)
            assert np.all(np.diag(m) >= 0.0)                 # never pushed apart


def test_anchor_rows_exact_on_a_star_only():
    star, chain = topology("star5"), topology("chain5")
    # leaf k of the star: its own law (15), gamma_dot = v - k (gamma_k - gamma_hat_1)
    assert link_block_rows("anchor", 1, 3, star) == [[0.0, -0.0], [-1.0, 1.0]]
    # a chain's leaves hang on vertices with other neighbours: all pure prediction
    assert all(link_block_rows("anchor", a, b, chain) == link_block_rows("nominal", a, b, chain)
               for a in chain for b in chain[a])
    # one link alone is a star: both rows exact, the whole eq. (14)
    pair = topology("chain2")
    assert link_block_rows("anchor", 1, 2, pair) == [[1.0, -1.0], [-1.0, 1.0]]
    assert link_block_rows("degree", 1, 2, star) == [[0.25, -0.25], [-1.0, 1.0]]
    with pytest.raises(ValueError, match="fleet"):
        link_block_rows("fleet", 1, 2, star)


def test_every_link_estimator_takes_the_delay_protocols():
    for e in LINK_BLOCKS:
        CoordinationParams("event", K_XI, 1.0, e, protocol="tau_max")
    assert ESTIMATORS[0] == "anchor" and set(ESTIMATORS) == set(LINK_BLOCKS) | {"fleet"}
    assert CoordinationCfg().estimator == ESTIMATORS[0]     # the scenario default
    assert set(get_args(CoordinationCfg.model_fields["estimator"].annotation)) == set(ESTIMATORS)


# ---- both ends stay equal -----------------------------------------------------------

def fleet_of(nb, estimator, eps, g0, **kw):
    params = CoordinationParams("event", K_XI, eps, estimator, **kw)
    return {i: Coordinator(i, nb, params, SP, g0) for i in nb}


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("name", TOPOLOGIES)
@pytest.mark.parametrize("estimator", LINK_BLOCKS)
def test_link_ends_equal_under_any_broadcasts(estimator, name, seed):
    """Protocol none: random gamma paths, the trigger plus broadcasts at random ticks;
    after every tick, every link's two blocks are equal to the last bit."""
    rng = np.random.default_rng(seed)
    nb = topology(name)
    gam = {i: float(rng.uniform(-5, 5)) for i in nb}
    cs = fleet_of(nb, estimator, 0.5, gam)
    sent = 0
    for tick in range(1, 601):
        for c in cs.values():
            c.advance(DT)
        for i in nb:
            gam[i] += DT * (V + rng.normal(0.0, 0.3))
        for i, c in cs.items():
            if c.broadcast_due(gam[i], tick) or rng.random() < 0.02:
                c.commit_broadcast(gam[i])
                sent += 1
                for j in nb[i]:
                    cs[j].on_gamma(i, gam[i])
        assert blocks_equal(cs), tick
    assert sent > 10 * len(nb)


def run_with_delays(nb, estimator, protocol, seed, ticks, delay_out, delay_back, eps=0.5):
    """Coordinators in the node's order per tick (apply_due, receive, advance, send);
    a message stamped t with delay d is handled at the first tick at or after t + d.
    Yields (tick, coordinators) after the receive phase."""
    rng = np.random.default_rng(seed)
    gam = {i: float(rng.uniform(-5, 5)) for i in nb}
    cs = fleet_of(nb, estimator, eps, gam, protocol=protocol, tau_max_s=4.5,
                  handshake_timeout_s=6.0, reply_latency_s=DT)
    speed = {i: V + rng.normal(0.0, 0.1) for i in nb}
    seq = dict.fromkeys(nb, 0)
    flight, d_out = [], {}
    for tick in range(ticks):
        t_us = tick * 100_000
        t = t_us * 1e-6
        for c in cs.values():
            c.apply_due(t)
        flight, _, _ = deliver_due(flight, t_us, cs, t)
        yield tick, cs
        for c in cs.values():
            c.advance(DT)
        for i in nb:
            if rng.random() < 0.02:
                speed[i] = V + rng.normal(0.0, 0.1)
            gam[i] += DT * speed[i]
        t_next_us = t_us + 100_000
        for i, c in cs.items():
            sends = []
            for dst in c.sends_due(gam[i], tick + 1):
                seq[i] += 1
                sends.append((dst, seq[i]))
                d = round(delay_out(rng) * 1e6)
                d_out[(i, seq[i])] = d
                flight.append((t_next_us + d, len(flight) + 10**9 * tick, "state", i, dst,
                               (seq[i], t_next_us * 1e-6, gam[i])))
            if sends:
                c.commit_sends(sends, gam[i], t_next_us * 1e-6)
            for dst, acked, t_update in c.take_replies():
                d = round(delay_back(rng, d_out[(dst, acked)] * 1e-6) * 1e6)
                flight.append((t_next_us + d, len(flight) + 10**9 * tick, "ack", i, dst,
                               (acked, t_update)))


@pytest.mark.parametrize("name", TOPOLOGIES)
@pytest.mark.parametrize("estimator", LINK_BLOCKS)
def test_link_ends_equal_under_tau_max_with_random_delays(estimator, name):
    """Delays below tau_max / 2 each way: both ends update at t_k + tau_max with the
    same value; and a vehicle's own estimate is the same in all its blocks (it sends
    on every free link when one triggers), the common anchor of ``anchor``."""
    nb = topology(name)
    draw = lambda g: g.uniform(0.0, 4.5 / 2 - 0.15)
    updates = 0
    for tick, cs in run_with_delays(nb, estimator, "tau_max", 7, 1200, draw,
                                    lambda g, d: draw(g)):
        assert blocks_equal(cs), tick
        if estimator in ("anchor", "nominal"):      # own rows: pure prediction
            for i, c in cs.items():
                assert len({c.blocks[j].estimate(i) for j in c.neighbours}) == 1, (tick, i)
    for c in cs.values():
        for p in c.protocols.values():
            assert p.counts == {"late": 0, "stale_ack": 0, "timeouts": 0, "resends": 0}
            updates += 1
    assert updates == sum(len(v) for v in nb.values())


@pytest.mark.parametrize("name", TOPOLOGIES)
@pytest.mark.parametrize("estimator", ("anchor", "per_link"))
def test_link_ends_equal_under_handshake_when_the_way_back_is_not_slower(estimator, name):
    nb = topology(name)
    for tick, cs in run_with_delays(nb, estimator, "handshake", 3, 1200,
                                    lambda g: g.uniform(0.0, 2.0),
                                    lambda g, d_out: g.uniform(0.0, 1.0) * d_out):
        assert blocks_equal(cs), tick


# ---- eq. (15) with the blocks converges -----------------------------------------------

def simulate_eq15(name, estimator, eps, T=600.0, seed=0, disturbed_s=100.0):
    """gamma_dot = v_bar_d + v_tilde_d (eq. 15 on each vehicle's estimates) + w_i, zero
    delay; w_i a constant speed error of up to 0.1 m/s for the first ``disturbed_s``
    (a target waiting for its vehicle, which no estimation block can predict), then 0.
    Returns (max_i |xi_i| at the end, broadcasts in the last third, in all)."""
    nb = topology(name)
    ids = sorted(nb)
    lap = normalized_laplacian(ids, [(a, b) for a in nb for b in nb[a] if a < b])
    rng = np.random.default_rng(seed)
    gam = {i: float(g) for i, g in zip(ids, rng.uniform(-10.0, 10.0, len(ids)))}
    w = {i: float(x) for i, x in zip(ids, rng.uniform(-0.1, 0.1, len(ids)))}
    cs = fleet_of(nb, estimator, eps, gam)
    n_ticks = round(T / DT)
    late = total = 0
    for tick in range(1, n_ticks + 1):
        on = tick * DT <= disturbed_s
        rates = {i: V + cs[i].correction(gam[i]) + (w[i] if on else 0.0) for i in ids}
        for i in ids:
            gam[i] += DT * rates[i]
            cs[i].advance(DT)
        for i in ids:
            if cs[i].broadcast_due(gam[i], tick):
                cs[i].commit_broadcast(gam[i])
                for j in cs:
                    if cs[j].hears(i):
                        cs[j].on_gamma(i, gam[i])
                total += 1
                late += tick > 2 * n_ticks // 3
    xi = lap @ np.array([gam[i] for i in ids])
    return float(np.abs(xi).max()), late, total


@pytest.mark.parametrize("eps", [0.25, 1.0, 4.0])
@pytest.mark.parametrize("seed", range(2))
def test_anchor_on_a_star_converges_as_the_full_eq14(eps, seed):
    """Star (the paper's graph): the anchor blocks leave no dead zone: xi -> 0 like
    eq. (14) over the whole fleet, far below the eps^2 of Sec. 4.2's ISS bound."""
    xi, late, _ = simulate_eq15("star3", "anchor", eps, seed=seed)
    xi_fleet, _, _ = simulate_eq15("star3", "fleet", eps, seed=seed)
    assert xi < 1e-3 * eps and xi_fleet < 1e-3 * eps
    assert late == 0           # exact blocks: no message once the disturbance is over


def test_per_link_on_a_star_has_the_dead_zone():
    """The old block: each link reaches its own agreement, the hub sits between them
    with an own-estimate error under eps^2 and never broadcasts again."""
    eps = 4.0
    worst = max(simulate_eq15("star3", "per_link", eps, seed=s)[0] for s in range(2))
    assert worst > 0.1 * eps


@pytest.mark.parametrize("eps", [0.25, 1.0, 4.0])
@pytest.mark.parametrize("name", TOPOLOGIES)
@pytest.mark.parametrize("estimator", ["anchor", "nominal", "fleet"])
def test_coordination_converges_below_eps2(estimator, name, eps):
    """Pure prediction leaves at most eps^2: at rest gamma_i = mean of its neighbours'
    anchors and each gamma_j is within eps^2 of its anchor, so |xi_i| < eps^2; and the
    broadcasts stop."""
    xi, late, _ = simulate_eq15(name, estimator, eps, seed=1)
    assert xi < eps
    assert late == 0

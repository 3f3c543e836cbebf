"""comms.impairments / channel / build / router: delay and loss statistics, drop
accounting, determinism of the per-link streams, lockstep release under a burst,
and validation of the channel section of a scenario.

Statistical tests use seeded numpy Generators; each tolerance is a few (4-5)
standard errors of the estimate at the sample size used, stated next to it, so a
correct implementation fails with probability far below 1e-4 (and, being seeded,
never flakes), while the wrong implementations named in each test miss by many
standard errors.
"""
from __future__ import annotations

import math
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest

from comms.build import channel_from_scenario
from comms.channel import Channel
from comms.impairments import (SOUND_SPEED_MPS, BernoulliLoss, DistanceDelay, FixedDelay,
                               GilbertElliottLoss, Link, NoLoss, ScheduledDelay,
                               TruncatedNormalDelay, UniformDelay)
from comms.messages import READY, RELEASE, STATE, GammaMessage, decode, encode
from comms.lockstep_clock import RELEASE as CLOCK_RELEASE
from comms.router import RouterCore
from runtime.config import load_scenario
from runtime.errors import ConfigError

PAPER = Path(__file__).resolve().parent.parent / "configs" / "paper"
NAIVE = PAPER / "strategy2-delay-naive.toml"
LOSS = PAPER / "strategy2-loss.toml"
EVENT = PAPER / "strategy2-event.toml"
STAR = {1: (2, 3), 2: (1,), 3: (1,)}       # the paper's topology: 1 talks to 2 and 3
DT_US = 100_000                            # 10 Hz control


def rng(seed=0):
    return np.random.default_rng(seed)


def draws(model, n, seed=0, t_s=0.0, range_m=math.nan):
    g = rng(seed)
    return np.array([model.draw(g, t_s, range_m) for _ in range(n)])


def losses(model, n, seed=0):
    g, state = rng(seed), {}
    return np.array([model.lost(g, state) for _ in range(n)], dtype=bool)


def loss_runs(lost: np.ndarray) -> np.ndarray:
    """Lengths of the maximal runs of consecutive True."""
    x = np.concatenate(([0], lost.astype(np.int8), [0]))
    d = np.diff(x)
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


def phi(x):
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def Phi(x):
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def truncated_normal_moments(mu, sigma, lo, hi):
    """Mean and variance of N(mu, sigma) restricted to [lo, hi] (standard formulas)."""
    a, b = (lo - mu) / sigma, (hi - mu) / sigma
    z = Phi(b) - Phi(a)
    mean = mu + sigma * (phi(a) - phi(b)) / z
    var = sigma ** 2 * (1.0 + (a * phi(a) - b * phi(b)) / z - ((phi(a) - phi(b)) / z) ** 2)
    return mean, var


# ---- delay models -------------------------------------------------------------------

def test_fixed_delay_is_constant_and_its_own_minimum():
    d = FixedDelay(0.7)
    x = draws(d, 200, t_s=3.0, range_m=500.0)
    assert np.all(x == 0.7) and d.minimum() == 0.7


@pytest.mark.parametrize("lo, hi", [(0.5, 2.0), (0.0, 0.3), (1.0, 1.0)])
def test_uniform_delay_mean_variance_support(lo, hi):
    n = 20_000
    x = draws(UniformDelay(lo, hi), n, seed=11)
    assert x.min() >= lo and x.max() <= hi
    w = hi - lo
    # SE of the mean: w / sqrt(12 n); of the sample variance: w^2 sqrt(1/80 - 1/144) / sqrt(n)
    se_mean = w / math.sqrt(12 * n)
    se_var = w * w * math.sqrt(1 / 80 - 1 / 144) / math.sqrt(n)
    assert abs(x.mean() - (lo + hi) / 2) <= 4 * se_mean + 1e-12
    assert abs(x.var() - w * w / 12) <= 4 * se_var + 1e-12
    if w > 0:   # it spreads over the whole interval, not a point or a sub-interval
        assert x.min() < lo + 0.01 * w and x.max() > hi - 0.01 * w
    assert UniformDelay(lo, hi).minimum() == lo


@pytest.mark.parametrize("mu, sigma, lo, hi", [
    (1.2, 0.4, 0.5, 2.0),     # link 2 -> 1 of delay-common.toml
    (0.2, 1.0, 0.0, 1.5),     # heavy truncation: mean far from mu and from a clipped normal
])
def test_truncated_normal_support_and_analytic_mean(mu, sigma, lo, hi):
    n = 20_000
    x = draws(TruncatedNormalDelay(mu, sigma, lo, hi), n, seed=5)
    assert x.min() >= lo and x.max() <= hi
    mean, var = truncated_normal_moments(mu, sigma, lo, hi)
    se = math.sqrt(var / n)                                # SE of the sample mean
    assert abs(x.mean() - mean) <= 4 * se
    assert abs(x.var() - var) <= 0.05 * var                 # ~5 SE of the sample variance
    # rejection, not clipping: no atom at the bounds
    assert np.mean((x == lo) | (x == hi)) == 0.0
    assert TruncatedNormalDelay(mu, sigma, lo, hi).minimum() == lo


def test_truncated_normal_differs_from_clipped_normal():
    """The second case above would also pass a clipped normal on support alone; its
    mean does not: the clipped mean is many standard errors away."""
    mu, sigma, lo, hi = 0.2, 1.0, 0.0, 1.5
    mean, var = truncated_normal_moments(mu, sigma, lo, hi)
    clipped = np.clip(rng(5).normal(mu, sigma, 20_000), lo, hi).mean()
    assert abs(clipped - mean) > 10 * math.sqrt(var / 20_000)


@pytest.mark.parametrize("base, c, r", [(0.0, SOUND_SPEED_MPS, 0.0), (0.2, 1500.0, 750.0),
                                        (1.0, 1480.0, 12.345), (0.05, 1500.0, 3000.0)])
def test_distance_delay_is_base_plus_range_over_sound_speed(base, c, r):
    d = DistanceDelay(base, c)
    assert d.draw(rng(), 7.0, r) == base + r / c
    assert d.minimum() == base


def test_distance_delay_through_channel_uses_true_range_at_send_time():
    pos = {1: lambda t: (0.0, 0.0), 2: lambda t: (300.0 + 10.0 * t, 400.0)}
    positions = lambda t: {k: f(t) for k, f in pos.items()}
    links = {(1, 2): Link(DistanceDelay(0.1), NoLoss(), rng()),
             (2, 1): Link(DistanceDelay(0.1), NoLoss(), rng())}
    ch = Channel({1: (2,), 2: (1,)}, links, positions)
    for k, t_us in enumerate([0, 2_000_000, 5_500_000]):
        ch.submit(1, k, STATE, t_us, b"x")
        rng_m = math.hypot(300.0 + 10.0 * t_us * 1e-6, 400.0)
        rec = ch.ledger[-1]
        assert round(rec.t_due * 1e6) == t_us + round((0.1 + rng_m / 1500.0) * 1e6)


def test_scheduled_delay_picks_piece_by_time():
    s = ScheduledDelay(((0.0, FixedDelay(1.0)), (10.0, FixedDelay(2.0)), (20.0, FixedDelay(3.0))))
    for t, want in [(0.0, 1.0), (9.999999, 1.0), (10.0, 2.0), (19.99, 2.0), (20.0, 3.0),
                    (1e5, 3.0)]:
        assert s.draw(rng(), t, math.nan) == want
    assert s.minimum() == 1.0
    # random schedules against a direct reference: the last piece starting at or before t
    g = rng(3)
    for _ in range(50):
        starts = np.concatenate(([0.0], np.sort(g.uniform(0, 100, 4))))
        s = ScheduledDelay(tuple((float(a), FixedDelay(float(k))) for k, a in enumerate(starts)))
        for t in g.uniform(0, 120, 20):
            assert s.draw(rng(), float(t), math.nan) == float(np.flatnonzero(starts <= t)[-1])
    assert ScheduledDelay(((0.0, FixedDelay(5.0)), (3.0, UniformDelay(0.2, 9.0)))).minimum() == 0.2


def test_scheduled_delay_of_delay_common_switches_at_250s():
    scn = load_scenario(NAIVE).scenario
    link = channel_from_scenario(scn).links[(1, 2)]
    before = np.array([link.decide(249.9)[1] for _ in range(2000)])
    after = np.array([link.decide(250.0 + k * 1e-3)[1] for k in range(2000)])
    assert before.min() >= 0.5 and before.max() <= 1.5
    assert after.min() >= 1.0 and after.max() <= 2.0
    # the two pieces really differ: half the later draws exceed the first piece's max
    assert np.mean(after > 1.5) > 0.4 and np.mean(before < 1.0) > 0.4


# ---- loss models --------------------------------------------------------------------

@pytest.mark.parametrize("p", [0.0, 0.05, 0.3, 1.0])
def test_bernoulli_loss_rate(p):
    n = 40_000
    x = losses(BernoulliLoss(p), n, seed=2)
    se = math.sqrt(p * (1 - p) / n)              # binomial SE
    assert abs(x.mean() - p) <= 4 * se + 1e-12
    if 0 < p < 1:  # memoryless: mean run of losses is 1 / (1 - p), within ~5 SE
        runs = loss_runs(x)
        sd = math.sqrt(p) / (1 - p)              # geometric run length sd
        assert abs(runs.mean() - 1 / (1 - p)) <= 5 * sd / math.sqrt(len(runs))


def ge_asymptotic_sd(m: GilbertElliottLoss) -> float:
    """sqrt of the asymptotic variance of the loss indicator's running mean:
    Var(X) + 2 sum_k Cov(X_0, X_k), Cov = (lb - lg)^2 pi (1 - pi) lambda^k."""
    pi = m.p_gb / (m.p_gb + m.p_bg)
    lam = 1.0 - m.p_gb - m.p_bg
    r = m.loss_rate()
    return math.sqrt(r * (1 - r) + 2 * (m.loss_bad - m.loss_good) ** 2 * pi * (1 - pi)
                     * lam / (1 - lam))


@pytest.mark.parametrize("model", [
    GilbertElliottLoss(0.05, 0.2),                  # pure bursts: rate 0.2, mean burst 5
    GilbertElliottLoss(0.1, 0.4, 0.15, 0.9),        # strategy2-loss.toml: rate 0.30
])
def test_gilbert_elliott_long_run_rate(model):
    n = 100_000
    x = losses(model, n, seed=9)
    # SE of the mean of a Markov-modulated sequence (autocorrelation included): ~0.003
    assert abs(x.mean() - model.loss_rate()) <= 4 * ge_asymptotic_sd(model) / math.sqrt(n)


def test_gilbert_elliott_loss_rate_formula():
    assert GilbertElliottLoss(0.1, 0.4, 0.15, 0.9).loss_rate() == pytest.approx(0.30)
    assert GilbertElliottLoss(0.05, 0.2).loss_rate() == pytest.approx(0.2)


def test_gilbert_elliott_bursts_are_1_over_p_bg_and_longer_than_bernoulli():
    n = 100_000
    ge = GilbertElliottLoss(0.05, 0.2)                 # loss_bad = 1, loss_good = 0
    runs = loss_runs(losses(ge, n, seed=4))
    # ~4000 runs, geometric(p_bg): sd sqrt(1 - p_bg) / p_bg = 4.47, SE ~0.07; 5 SE
    sd = math.sqrt(1 - ge.p_bg) / ge.p_bg
    assert abs(runs.mean() - 1 / ge.p_bg) <= 5 * sd / math.sqrt(len(runs))
    bern = loss_runs(losses(BernoulliLoss(ge.loss_rate()), n, seed=4))
    assert bern.mean() == pytest.approx(1.25, abs=0.05)  # 1 / (1 - 0.2)
    assert runs.mean() > 3 * bern.mean()
    # the configured mixed case is burstier than Bernoulli at its own rate, too
    mixed = GilbertElliottLoss(0.1, 0.4, 0.15, 0.9)
    r_mixed = loss_runs(losses(mixed, n, seed=6)).mean()
    r_bern = loss_runs(losses(BernoulliLoss(mixed.loss_rate()), n, seed=6)).mean()
    assert r_mixed > r_bern + 0.3                     # ~1.95 vs 1/(1-0.3) = 1.43, SE ~0.01


def test_gilbert_elliott_loss_follows_state():
    """loss_bad = 1, loss_good = 0: the loss sequence is the Bad-state sequence, and
    the state is kept in the dict the Link passes in."""
    g, state = rng(1), {}
    m = GilbertElliottLoss(0.3, 0.3)
    for _ in range(500):
        lost = m.lost(g, state)
        assert lost == state["bad"]


# ---- outages, rate limit, drop-reason order ------------------------------------------

def test_outages_drop_exactly_messages_in_half_open_windows():
    outages = ((10.0, 20.0), (35.5, 36.0), (80.0, 80.000001))
    link = Link(FixedDelay(0.1), NoLoss(), rng(), outages)
    g = rng(8)
    times = [a for a, _ in outages] + [b for _, b in outages] + [9.999999, 19.999999, 35.499999]
    times += list(np.round(g.uniform(0, 100, 3000), 6))
    for t in times:
        reason, delay = link.decide(float(t))
        inside = any(a <= t < b for a, b in outages)
        assert (reason == "outage") == inside, t
        if not inside:
            assert reason is None and delay == 0.1


@pytest.mark.parametrize("rate_hz", [2.0, 3.0, 10.0, 0.25])
def test_rate_limit_at_most_rate_per_second(rate_hz):
    link = Link(FixedDelay(0.0), NoLoss(), rng(), (), rate_hz)
    g = rng(int(rate_hz * 4))
    t_us = np.cumsum(g.integers(1, 400_000, 3000))          # sends on the microsecond grid
    passed, fates = [], []
    last = None
    for t in t_us * 1e-6:
        reason, _ = link.decide(float(t))
        fates.append(reason)
        # the rule: pass iff at least 1/rate since the last message that passed
        expect_pass = last is None or t - last >= 1.0 / rate_hz - 1e-9
        assert (reason is None) == expect_pass
        assert reason in (None, "rate_limit")
        if reason is None:
            passed.append(t)
            last = t
    passed = np.array(passed)
    # any window [t, t + 1 s) holds at most rate_hz passed messages
    most = max(np.searchsorted(passed, t + 1.0, side="left") - k for k, t in enumerate(passed))
    assert most <= max(1, math.floor(rate_hz + 1e-9))
    assert "rate_limit" in fates and None in fates[1:]


def test_rate_limit_at_10hz_sends_passes_exactly_rate():
    link = Link(FixedDelay(0.0), NoLoss(), rng(), (), 2.0)
    fates = [link.decide(k * DT_US * 1e-6)[0] for k in range(600)]   # 60 s at 10 Hz
    assert fates.count(None) == 120 and fates.count("rate_limit") == 480
    assert [k for k, f in enumerate(fates) if f is None][:4] == [0, 5, 10, 15]


def test_drop_order_outage_before_rate_and_outage_uses_no_slot():
    link = Link(FixedDelay(0.0), NoLoss(), rng(), ((0.55, 0.65),), 2.0)
    assert link.decide(0.0)[0] is None
    assert link.decide(0.1)[0] == "rate_limit"
    assert link.decide(0.6)[0] == "outage"          # would pass the rate check; outage first
    # the outage message took no slot: 0.9 is 0.9 s after the last pass (0.0)
    assert link.decide(0.9)[0] is None
    assert link.decide(1.2)[0] == "rate_limit"      # 0.3 s after 0.9


def test_drop_order_rate_before_loss_and_slot_used_by_lost_message():
    g = rng(1)
    link = Link(FixedDelay(0.0), BernoulliLoss(1.0), g, (), 2.0)
    assert link.decide(0.0)[0] == "loss"            # passed the rate check, then lost
    before = g.bit_generator.state
    assert link.decide(0.1)[0] == "rate_limit"      # slot used by the lost message
    assert g.bit_generator.state == before          # a rate-limited message draws nothing
    assert link.decide(0.5)[0] == "loss"


def test_outage_makes_no_draws_and_loss_makes_no_delay_draw():
    g = rng(2)
    link = Link(UniformDelay(0.0, 1.0), BernoulliLoss(0.5), g, ((5.0, 6.0),))
    before = g.bit_generator.state
    assert link.decide(5.5) == ("outage", 0.0)
    assert g.bit_generator.state == before
    twin = rng(2)
    for k in range(200):        # the twin replays the documented draws: loss, then delay
        reason, delay = link.decide(float(k) + 0.5)
        if k == 5:
            assert reason == "outage"
            continue
        lost = twin.random() < 0.5
        assert (reason == "loss") == lost
        if not lost:
            assert reason is None and delay == twin.uniform(0.0, 1.0)


# ---- channel ledger -----------------------------------------------------------------

def star_channel(seed=0):
    g = np.random.default_rng(seed)
    mk = lambda d, l, **kw: Link(d, l, np.random.default_rng(g.integers(2**32)), **kw)
    links = {(1, 2): mk(UniformDelay(0.3, 2.0), BernoulliLoss(0.2)),
             (2, 1): mk(TruncatedNormalDelay(1.0, 0.5, 0.2, 2.5), GilbertElliottLoss(0.1, 0.3)),
             (1, 3): mk(FixedDelay(0.7), NoLoss(), outages=((3.0, 6.0),)),
             (3, 1): mk(UniformDelay(0.2, 0.9), NoLoss(), max_rate_hz=2.0)}
    return Channel(dict(STAR), links)


def test_ledger_accounts_for_every_copy_at_every_release():
    ch = star_channel()
    g = rng(21)
    released = []
    t_release = 0
    seqs = Counter()
    for step in range(1500):
        sender = int(g.choice([1, 2, 3]))
        t_us = step * 10_000
        seqs[sender] += 1
        dst = int(g.choice([0, 0, 0] + list(STAR[sender]) + [sender % 3 + 1]))
        ch.submit(sender, seqs[sender], STATE, t_us, encode(GammaMessage(sender, seqs[sender],
                                                                      t_us * 1e-6, 0.0, dst=dst)),
                  dst=dst)
        if step % 37 == 0:
            t_release = max(t_release, t_us - int(g.integers(0, 3_000_000)))
            released += ch.release(t_release)
            c = ch.counts()
            assert c["messages_submitted"] == len(ch.ledger)
            assert c["messages_submitted"] == (c["messages_delivered"] + c["messages_dropped"]
                                               + c["messages_in_flight"])
            assert c["messages_delivered"] == len(released)
            # released are exactly those due by the release time, so far
            for rec in ch.ledger:
                if rec.fate == "in_flight":
                    assert round(rec.t_due * 1e6) > t_release
                elif rec.fate == "delivered":
                    assert round(rec.t_due * 1e6) <= t_release
    fates = Counter(r.fate for r in ch.ledger)
    assert {"delivered", "in_flight", "dropped:loss", "dropped:outage", "dropped:rate_limit",
            "dropped:not_neighbour"} <= set(fates)
    for rec in ch.ledger:
        if rec.fate == "delivered":
            assert rec.t_deliver == rec.t_due          # lockstep: exactly the drawn time
            assert rec.t_due >= rec.t_send
        elif rec.fate.startswith("dropped"):
            assert rec.t_deliver is None and math.isnan(rec.t_due)
        else:
            assert rec.t_deliver is None and not math.isnan(rec.t_due)


def test_release_order_is_due_time_then_submission():
    ch = star_channel(seed=3)
    for k in range(400):
        ch.submit(1 + k % 3, k, STATE, k * 50_000, k.to_bytes(4, "little"))
    index = {}
    for n, rec in enumerate(ch.ledger):
        index.setdefault(rec.seq, []).append(n)
    out = ch.release(10**9)
    keys = []
    pos = Counter()
    for dst, payload in out:
        seq = int.from_bytes(payload, "little")
        cands = [n for n in index[seq] if ch.ledger[n].dst == dst]
        n = cands[pos[(seq, dst)]]
        pos[(seq, dst)] += 1
        keys.append((round(ch.ledger[n].t_due * 1e6), n))
    assert keys == sorted(keys) and len(keys) == ch.counts()["messages_delivered"] > 100


def test_release_holds_what_is_due_later():
    ch = Channel({1: (2,), 2: (1,)}, {(1, 2): Link(FixedDelay(0.5), NoLoss(), rng()),
                                     (2, 1): Link(FixedDelay(0.5), NoLoss(), rng())})
    ch.submit(1, 1, STATE, 1_000_000, b"a")
    assert ch.release(1_499_999) == []
    assert ch.next_due_us() == 1_500_000
    assert ch.release(1_500_000) == [(2, b"a")]
    assert ch.ledger[0].t_deliver == 1.5 and ch.release(10**9) == []


def test_unicast_and_topology():
    ch = star_channel(seed=4)
    ch.submit(1, 1, STATE, 0, b"u", dst=3)          # unicast to a neighbour: one record
    assert [(r.dst, r.fate) for r in ch.ledger] == [(3, "in_flight")]
    ch.submit(2, 1, STATE, 0, b"v", dst=3)          # 3 is not 2's neighbour
    assert (ch.ledger[-1].dst, ch.ledger[-1].fate) == (3, "dropped:not_neighbour")
    ch.submit(2, 2, STATE, 0, b"w", dst=2)          # itself
    assert ch.ledger[-1].fate == "dropped:not_neighbour"
    ch.submit(2, 3, STATE, 0, b"b")                 # broadcast of 2 reaches only 1
    assert [r.dst for r in ch.ledger[3:]] == [1]
    ch.submit(1, 2, STATE, 0, b"c")                 # broadcast of 1 reaches 2 and 3
    assert sorted(r.dst for r in ch.ledger[4:]) == [2, 3]
    out = ch.release(10**9)
    assert (3, b"v") not in out and (3, b"w") not in out and (2, b"w") not in out
    assert all(not (p == b"b" and d == 3) for d, p in out)


def test_topology_property_no_copy_reaches_a_non_neighbour():
    ch = star_channel(seed=5)
    g = rng(6)
    for k in range(600):
        s = int(g.integers(1, 4))
        ch.submit(s, k, STATE, k * 20_000, bytes([s]), dst=int(g.integers(0, 4)))
    for dst, payload in ch.release(10**9):
        assert dst in STAR[payload[0]]
    for rec in ch.ledger:
        if rec.dst not in STAR[rec.src]:
            assert rec.fate == "dropped:not_neighbour"


def test_min_delay_is_smallest_configured_minimum():
    g = rng()
    links = {(1, 2): Link(UniformDelay(0.8, 2.0), NoLoss(), g),
             (2, 1): Link(TruncatedNormalDelay(1.0, 0.5, 0.35, 2.0), NoLoss(), g),
             (1, 3): Link(ScheduledDelay(((0.0, FixedDelay(3.0)), (9.0, DistanceDelay(0.3)))),
                          NoLoss(), g),
             (3, 1): Link(FixedDelay(0.9), NoLoss(), g)}
    assert Channel(dict(STAR), links).min_delay_us() == 300_000
    links[(1, 3)] = Link(FixedDelay(0.61), NoLoss(), g)
    assert Channel(dict(STAR), links).min_delay_us() == 350_000
    del links[(3, 1)]                               # a perfect (absent) link: zero delay
    assert Channel(dict(STAR), links).min_delay_us() == 0
    # from a scenario: delay-common's smallest lows are 0.5 s
    assert channel_from_scenario(load_scenario(NAIVE).scenario).min_delay_us() == 500_000
    scn = load_scenario(NAIVE, ["channel.links.2.delay.low_s=0.25"]).scenario
    assert channel_from_scenario(scn).min_delay_us() == 250_000


# ---- determinism of the per-link streams ----------------------------------------------

def submit_script(ch, order):
    """Messages of each sender on the 10 Hz grid, submitted in the given sender order."""
    for k, s in order:
        ch.submit(s, k, STATE, k * DT_US, encode(GammaMessage(s, k, k * 0.1, 1.0)))


def script(seed=0, n=400):
    g = rng(seed)
    return [(k, int(s)) for k in range(1, n + 1) for s in g.permutation([1, 2, 3])[:g.integers(1, 4)]]


@pytest.mark.parametrize("path", [NAIVE, LOSS])
def test_same_scenario_same_ledger(path):
    a = channel_from_scenario(load_scenario(path).scenario)
    b = channel_from_scenario(load_scenario(path).scenario)
    s = script()
    submit_script(a, s)
    submit_script(b, s)
    a.release(30_000_000)
    b.release(30_000_000)
    la = [r.as_dict() for r in a.sorted_ledger()]
    assert la == [r.as_dict() for r in b.sorted_ledger()] and len(la) > 500


def test_other_seed_other_delays_and_fates():
    s = script()
    chans = {}
    for path in (NAIVE, LOSS):
        for seed in (1, 2):
            ch = channel_from_scenario(load_scenario(path, [f"run.seed={seed}"]).scenario)
            submit_script(ch, s)
            chans[(path, seed)] = ch
    dues = {seed: [r.t_due for r in chans[(NAIVE, seed)].ledger] for seed in (1, 2)}
    assert sum(a != b for a, b in zip(dues[1], dues[2])) > 0.9 * len(dues[1])
    fates = {seed: [r.fate for r in chans[(LOSS, seed)].ledger] for seed in (1, 2)}
    assert fates[1] != fates[2]
    # seed 1 is the default of common.toml
    ch = channel_from_scenario(load_scenario(NAIVE).scenario)
    submit_script(ch, s)
    assert [r.t_due for r in ch.ledger] == dues[1]


def test_each_directed_link_has_its_own_stream():
    """Same model on every link (strategy2-loss): the fates of one sender's broadcasts
    on its two links, and of the two directions of a link, are not the same sequence."""
    ch = channel_from_scenario(load_scenario(LOSS).scenario)
    for k in range(1, 401):
        for s in (1, 2, 3):
            ch.submit(s, k, STATE, k * DT_US, b"x")
    fates = defaultdict(list)
    for r in ch.ledger:
        fates[(r.src, r.dst)].append(r.fate)
    assert fates[(1, 2)] != fates[(1, 3)] and fates[(1, 2)] != fates[(2, 1)]
    assert fates[(2, 1)] != fates[(3, 1)]
    for f in fates.values():                    # each near the 30 % of the model (SE ~0.04)
        assert abs(f.count("dropped:loss") / len(f) - 0.30) < 0.15


@pytest.mark.parametrize("path", [NAIVE, LOSS])
def test_per_link_streams_independent_of_sender_interleaving(path):
    scn = load_scenario(path).scenario
    s = script(seed=1)
    by_sender = sorted(s, key=lambda m: (m[1], m[0]))     # all of 1, then 2, then 3
    reverse = sorted(s, key=lambda m: (-m[1], m[0]))      # 3, then 2, then 1, each in time order
    per_link = []
    for order in (s, by_sender, reverse):
        ch = channel_from_scenario(scn)
        submit_script(ch, order)
        links = defaultdict(list)
        for r in ch.ledger:
            links[(r.src, r.dst)].append((r.seq, r.fate, r.as_dict()["t_due"]))
        per_link.append(dict(links))
    assert per_link[0] == per_link[1] == per_link[2]
    assert set(per_link[0]) == {(1, 2), (2, 1), (1, 3), (3, 1)}


# ---- router under a burst -------------------------------------------------------------

def fenced(router):
    """Every vehicle's lockstep fence (a READY gamma message on Zenoh) is in."""
    for v in router.ids:
        assert router.on_payload(v, encode(GammaMessage(v, 0, 0.0, 0.0, READY))) == ([], [])
    return router


def collect(per, release):
    """Append a Release to per-vehicle streams: ('D', src, seq) copies, ('R', tick, n) marks."""
    for dst, payload in release.data:
        m = decode(payload)
        per[dst].append(("D", m.sender, m.seq))
    for dst, mark in release.marks:
        assert (mark.kind, mark.vehicle_id) == (CLOCK_RELEASE, dst)
        per[dst].append(("R", mark.tick, mark.count))


def test_router_burst_lockstep_release_and_lookahead():
    scn = load_scenario(NAIVE).scenario
    ch = channel_from_scenario(scn)
    router = fenced(RouterCore(ch, (1, 2, 3), DT_US))
    assert router.lookahead == 5                    # 0.5 s minimum delay / 0.1 s tick
    per = defaultdict(list)
    seq = Counter()
    for v in (1, 2, 3):                             # burst: 500 STATE each in tick 0
        for _ in range(500):
            seq[v] += 1
            assert router.on_payload(v, encode(GammaMessage(v, seq[v], 0.1, float(seq[v])))) == ([], [])
    assert len(ch.ledger) == 500 * 4               # 1 has two neighbours
    assert router.on_ready(1, 1, 500) == ([], [])
    assert router.on_ready(2, 1, 500) == ([], [])   # not everyone is ready: nothing moves
    first = router.on_ready(3, 1, 500)
    collect(per, first)
    assert {(d, m.tick) for d, m in first.marks} == {(v, k) for v in (1, 2, 3) for k in range(0, 7)}
    assert max(m.tick for _, m in first.marks) == 1 + router.lookahead   # RELEASE(r + L) on READY(r)
    assert all(r.fate == "in_flight" for r in ch.ledger if r.t_due > 0.6 + 1e-9)
    for k in range(2, 30):                          # later ticks: a few messages, then READY(k)
        for v in (1, 2, 3):
            if k % 3 == v % 3:
                seq[v] += 1
                collect(per, router.on_payload(v, encode(GammaMessage(v, seq[v], k * 0.1, 1.0))))
            collect(per, router.on_ready(v, k, seq[v]))
    assert router.released_tick == 29 + router.lookahead
    c = ch.counts()
    assert c["messages_submitted"] == c["messages_delivered"] + c["messages_in_flight"]
    assert c["messages_dropped"] == 0
    due = {(r.src, r.dst, r.seq): round(r.t_due * 1e6) for r in ch.ledger}
    for v, events in per.items():
        ticks = [e[1] for e in events if e[0] == "R"]
        assert ticks == list(range(0, router.released_tick + 1))   # every mark once, in order
        last_mark, copies = -1, 0
        for e in events:
            if e[0] == "R":
                assert e[2] == copies                # the mark counts every copy given so far
                last_mark = e[1]
                continue
            copies += 1
            t_due = due[(e[1], v, e[2])]
            # delivered before the first mark at or after its due time, after the one before it
            assert (last_mark + 1) * DT_US >= t_due > last_mark * DT_US
    delivered = [r for r in ch.ledger if r.fate == "delivered"]
    assert len(delivered) == sum(1 for ev in per.values() for e in ev if e[0] == "D")
    assert all(r.t_due <= router.released_tick * 0.1 + 1e-9 for r in delivered)
    assert all(r.t_due > router.released_tick * 0.1 for r in ch.ledger if r.fate == "in_flight")


def test_router_holds_a_ready_that_overtook_its_data():
    ch = channel_from_scenario(load_scenario(EVENT).scenario)
    router = RouterCore(ch, (1, 2, 3), DT_US)
    assert router.lookahead == 0
    fence = lambda v: router.on_payload(v, encode(GammaMessage(v, 0, 0.0, 0.0, READY)))
    for v in (2, 3):
        fence(v)
        assert router.on_ready(v, 0, 0) == ([], [])
    assert router.on_ready(1, 0, 0) == ([], [])     # vehicle 1's fence is not in yet
    assert router.released_tick == -1 and router.held == {1: (0, 0)}
    out = fence(1)
    assert [(d, m.tick, m.count) for d, m in out.marks] == [(1, 0, 0), (2, 0, 0), (3, 0, 0)]
    assert fence(1) == ([], []) and router.received[1] == 0   # repeated fences: not counted
    # tick 0: vehicle 1 broadcasts; its READY(1) arrives before the message itself
    for v in (2, 3):
        router.on_ready(v, 1, 0)
    assert router.on_ready(1, 1, 1) == ([], [])
    out = router.on_payload(1, encode(GammaMessage(1, 1, 0.1, 3.0)))
    assert sorted(d for d, _ in out.data) == [2, 3]  # edges 1-2 and 1-3, no delay
    assert [(d, m.tick, m.count) for d, m in out.marks] == [(1, 1, 0), (2, 1, 1), (3, 1, 1)]


def test_router_answers_a_repeated_ready_with_its_marks_again():
    ch = channel_from_scenario(load_scenario(NAIVE).scenario)
    router = fenced(RouterCore(ch, (1, 2, 3), DT_US))
    first = [router.on_ready(v, 0, 0) for v in (1, 2, 3)][-1]
    again = router.on_ready(2, 0, 0)                # vehicle 2 lost its marks: READY(0) again
    assert again.data == [] and again.marks == [(d, m) for d, m in first.marks if d == 2]
    assert len(again.marks) == 1 + router.lookahead
    for v in (1, 2, 3):
        router.on_ready(v, 1, 0)
    assert [m.tick for _, m in router.on_ready(2, 1, 0).marks] == list(range(1, 2 + router.lookahead))
    assert router.on_ready(2, 0, 0) == ([], []) and router.rejected["stale_ready"] == 1


def test_router_lookahead_zero_below_one_tick():
    for path, extra, want in [(LOSS, [], 0), (NAIVE, ["channel.links.3.delay.low_s=0.05"], 0),
                              (NAIVE, ["channel.links.3.delay.low_s=0.15"], 1)]:
        ch = channel_from_scenario(load_scenario(path, extra).scenario)
        router = fenced(RouterCore(ch, (1, 2, 3), DT_US))
        assert router.lookahead == want
        marks = []
        for v in (1, 2, 3):
            marks += router.on_ready(v, 1, 0).marks
        assert max(m.tick for _, m in marks) == 1 + want


def test_router_rejects_and_counts_bad_payloads_without_raising():
    ch = channel_from_scenario(load_scenario(NAIVE).scenario)
    router = RouterCore(ch, (1, 2, 3), DT_US)
    good = encode(GammaMessage(2, 1, 0.1, 1.0))
    bad = {
        "malformed": [b"", b"\x00" * 36, good[:-1], good + b"\x00"],
        "version": [bytes([good[0], 1]) + good[2:]],
        "non_finite": [encode(GammaMessage(1, 1, 0.1, float("nan")))],
        "out_of_range": [encode(GammaMessage(1, 1, 0.1, 1e9))],
        "sender_mismatch": [good, encode(GammaMessage(3, 1, 0.1, 0.0, READY))],
        "unexpected_kind": [encode(GammaMessage(1, 1, 0.1, 0.0, RELEASE))],
    }
    for payloads in bad.values():
        for p in payloads:
            assert router.on_payload(1, p) == ([], [])
    assert dict(router.rejected) == {k: len(v) for k, v in bad.items()}
    assert router.received[1] == sum(len(v) for v in bad.values())   # each counts for READY
    assert ch.ledger == []                          # nothing reached the channel
    assert router.ready == {} and router.fenced == set()   # 3's READY is no fence for 1
    router.on_payload(1, encode(GammaMessage(1, 0, 0.0, 0.0, READY)))
    router.on_ready(1, 5, router.received[1])
    assert router.on_ready(1, 4, 0) == ([], [])
    assert router.rejected["stale_ready"] == 1 and router.ready[1] == 5


# ---- config validation of the channel section -----------------------------------------

@pytest.mark.parametrize("path, sets, words", [
    (EVENT, ["channel.delay.model=uniform", "channel.delay.low_s=2.0", "channel.delay.high_s=1.0"],
     ["high_s", "low_s", "uniform"]),
    (EVENT, ["channel.delay.model=gaussian"], ["channel.delay", "gaussian", "uniform",
                                               "truncated_normal"]),
    (EVENT, ["channel.loss.model=bernoulli", "channel.loss.p=1.5"], ["channel.loss", "p", "1.5"]),
    (EVENT, ["channel.loss.model=gilbert_elliott", "channel.loss.p_gb=0.0",
             "channel.loss.p_bg=0.5"], ["p_gb"]),
    (EVENT, ["channel.outages=[[10.0, 5.0]]"], ["outages", "10.0", "5.0", "end after"]),
    (EVENT, ["channel.outages=[[5.0, 5.0]]"], ["outages", "end after"]),
    (EVENT, ["channel.links=[{src = 2, dst = 3}]"], ["channel.links", "2 -> 3", "topology"]),
    (NAIVE, ["channel.links.0.dst=3", "channel.links.0.src=2"], ["channel.links", "2 -> 3"]),
    (EVENT, ["coordination.delay_protocol=handshake", "coordination.mode=continuous"],
     ["delay_protocol", "handshake", "event"]),
    (EVENT, ["coordination.delay_protocol=tau_max", "coordination.estimator=fleet"],
     ["delay_protocol", "per_link"]),
    (EVENT, ["channel.delay_schedule=[{from_s = 5.0, delay = {model = \"fixed\"}}]"],
     ["delay_schedule", "from_s"]),
    (EVENT, ["channel.delay.model=truncated_normal", "channel.delay.mean_s=3.0",
             "channel.delay.std_s=1.0", "channel.delay.high_s=2.0"], ["truncated_normal", "mean_s"]),
])
def test_channel_config_errors_name_key_or_rule(path, sets, words):
    with pytest.raises(ConfigError) as exc:
        load_scenario(path, sets)
    text = str(exc.value)
    for w in words:
        assert w in text, (w, text)


def test_valid_channel_overrides_build_the_configured_links():
    scn = load_scenario(EVENT, ["channel.delay.model=uniform", "channel.delay.low_s=0.2",
                                "channel.delay.high_s=0.4", "channel.loss.model=bernoulli",
                                "channel.loss.p=0.5", "channel.outages=[[1.0, 2.0]]",
                                "channel.max_rate_hz=5.0",
                                "channel.links=[{src = 2, dst = 1, delay = {model = \"fixed\", "
                                "value_s = 0.3}}]"]).scenario
    ch = channel_from_scenario(scn)
    assert set(ch.links) == {(1, 2), (2, 1), (1, 3), (3, 1)}
    l12, l21 = ch.links[(1, 2)], ch.links[(2, 1)]
    assert l12.delay == UniformDelay(0.2, 0.4) and l12.loss == BernoulliLoss(0.5)
    assert l12.outages == ((1.0, 2.0),) and l12.max_rate_hz == 5.0
    assert l21.delay == FixedDelay(0.3)
    assert ch.min_delay_us() == 200_000


def test_channel_defaults_still_apply_to_links_overriding_only_the_delay():
    scn = load_scenario(NAIVE, ["channel.loss.model=bernoulli", "channel.loss.p=1.0",
                                "channel.outages=[[0.0, 1000.0]]"]).scenario
    ch = channel_from_scenario(scn)
    for k in range(50):
        ch.submit(1, k, STATE, k * DT_US, b"x")
    assert all(r.fate.startswith("dropped") for r in ch.ledger)


def test_realtime_ready_far_ahead_of_the_clock_cannot_end_the_run():
    """An authenticated vehicle (or a bug) claiming the last tick at 41 s of a 520 s run:
    counted as future_ready, no progress recorded; a plausible one still counts."""
    ch = channel_from_scenario(load_scenario(EVENT).scenario)
    router = RouterCore(ch, (1, 2, 3), DT_US)
    now_us = 41_000_000
    for v in (1, 2, 3):
        assert router.on_payload(v, encode(GammaMessage(v, 5200, 0.0, 0.0, READY)), now_us) == ([], [])
    assert router.rejected["future_ready"] == 3 and not router.all_ready(5200)
    assert router.ready == {}
    router.on_payload(2, encode(GammaMessage(2, 410 + 50, 0.0, 0.0, READY)), now_us)  # 5 s ahead: start-up slack
    assert router.ready == {2: 460} and router.rejected["future_ready"] == 3

"""The channel model on the full paper scenario: the ledger, the delay protocols, loss (in process)."""
from __future__ import annotations

import pytest

from conftest import run_paper
from sil.results.metrics import estimator_desync

NAMES = ("strategy2-event", "strategy2-delay-naive", "strategy2-delay-handshake",
         "strategy2-delay-taumax", "strategy2-loss")


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in NAMES:
        metrics, result = run_paper(name, 1)
        metrics.update(result.message_counts)
        metrics.update(estimator_desync(result.recorder.estimates))
        out[name] = (metrics, result)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_ledger_accounts_for_every_message(runs, name):
    m, result = runs[name]
    ledger = result.channel.ledger
    assert m["messages_submitted"] == len(ledger) == (
        m["messages_delivered"] + m["messages_dropped"] + m["messages_in_flight"])
    for rec in ledger:
        if rec.fate == "delivered":
            assert rec.t_deliver == rec.t_due >= rec.t_send   # at exactly the drawn time
        else:
            assert rec.t_deliver is None


def test_delays_are_drawn_not_fixed(runs):
    delays = [r.t_due - r.t_send for r in runs["strategy2-delay-naive"][1].channel.ledger]
    assert min(delays) >= 0.5 - 1e-9 and max(delays) <= 2.0 + 1e-9
    assert len({round(d, 6) for d in delays}) > 0.9 * len(delays)


@pytest.mark.parametrize("protocol", ["strategy2-delay-handshake", "strategy2-delay-taumax"])
def test_protocols_keep_coordination_under_delay(runs, protocol):
    base = runs["strategy2-event"][0]["coordination_error_final"]
    # tightened from 2 base + 0.2 (base was per_link's 0.81): the anchor estimator's goal holds
    # under delay too
    assert runs[protocol][0]["coordination_error_final"] <= min(2 * base + 0.05, 0.3)


def test_tau_max_keeps_both_ends_equal_and_naive_does_not(runs):
    naive = runs["strategy2-delay-naive"][0]
    assert naive["estimator_desync_max"] > 1.0
    assert runs["strategy2-delay-taumax"][0]["estimator_desync_max"] < naive["estimator_desync_max"]
    assert runs["strategy2-delay-taumax"][0]["estimator_desync_max"] == 0.0


def test_handshake_desync_below_naive(runs):
    """With the guard time covering the scenario's delay asymmetry, both ends meet."""
    hs, naive = runs["strategy2-delay-handshake"][0], runs["strategy2-delay-naive"][0]
    assert hs["estimator_desync_max"] < naive["estimator_desync_max"]
    assert hs["estimator_desync_p99"] < naive["estimator_desync_p99"]


def test_handshake_without_guard_time_keeps_the_tau_tilde_residual(runs):
    """The paper's pure handshake: exact most of the time, off when a reply is slower."""
    m, result = run_paper("strategy2-delay-handshake", 1, "coordination.handshake_margin_s=0.0")
    d = estimator_desync(result.recorder.estimates)
    assert d["estimator_desync_max"] > 0.1
    assert d["estimator_desync_p99"] < runs["strategy2-delay-naive"][0]["estimator_desync_p99"]


def test_no_delay_means_no_desync(runs):
    assert runs["strategy2-event"][0]["estimator_desync_max"] == 0.0


def test_formation_converges_with_30_percent_loss(runs):
    m, result = runs["strategy2-loss"]
    lost = sum(r.fate == "dropped:loss" for r in result.channel.ledger)
    assert 0.15 < lost / len(result.channel.ledger) < 0.45      # about 30 % (few messages)
    assert m["formation_error_final_m"] < 1.0          # was 2.0 (per_link: 1.0)

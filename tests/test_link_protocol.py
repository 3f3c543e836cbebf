"""autopilot.core.link_protocol: the Sec. 4.3 delay protocols (handshake, tau_max) as
state machines driven by hand with explicit sim times, alone and through the
Coordinator's general interface.

Vehicle i = 1 sends its gamma to j = 2 on the link {1, 2}; both run the eq. (14)
block over that link with the Laplacian [[1, -1], [-1, 1]].
"""
from __future__ import annotations

import numpy as np
import pytest

from autopilot.core.coordinator import CoordinationParams, Coordinator, EstimatorBlock
from autopilot.core.link_protocol import LinkProtocol
from autopilot.core.paths import ConstantSpeed
from conftest import deliver_due

V = 1.25                       # v_bar_d [m/s]
SP = ConstantSpeed(V)
LINK = [[1.0, -1.0], [-1.0, 1.0]]
TAU_MAX = 4.5
TIMEOUT = 6.0
LATENCY = 0.1
EPS2 = 1.0


def pair(kind, g0=(0.0, 0.0), tau_max=TAU_MAX, timeout=TIMEOUT):
    """(i's protocol on link {1,2}, j's protocol on the same link)."""
    gamma0 = {1: g0[0], 2: g0[1]}
    a = LinkProtocol(kind, 1, 2, EstimatorBlock((1, 2), LINK, gamma0), SP, tau_max, timeout,
                     LATENCY)
    b = LinkProtocol(kind, 2, 1, EstimatorBlock((2, 1), LINK, gamma0), SP, tau_max, timeout,
                     LATENCY)
    return a, b


def snapshot(p: LinkProtocol):
    return (None if p.pending is None else (p.pending.seq, p.pending.gamma, p.pending.t_send,
                                            p.pending.acked),
            p.resend, list(p.scheduled), dict(p.counts), list(p.block.gamma_hat))


def both_due(a, b, t):
    a.due_updates(t)
    b.due_updates(t)


def test_unknown_protocol_refused():
    with pytest.raises(ValueError):
        pair("none")


# ---- normal exchange ----------------------------------------------------------------

@pytest.mark.parametrize("t_k, tau_out, tau_back", [
    (2.0, 1.3, 0.9), (0.30000000000000004, 2.0, 2.0), (123.7, 0.05, 0.01), (7.1, 2.1, 2.1)])
def test_tau_max_normal_exchange_both_ends_equal(t_k, tau_out, tau_back):
    a, b = pair("tau_max")
    g = 10.0
    assert a.send_due(g, EPS2)
    a.commit_send(1, g, t_k)
    t_rx = t_k + tau_out
    t_update = b.on_state(1, t_k, g, t_rx)
    assert t_update == t_k + TAU_MAX                 # exactly t_k + tau_max
    t_ack = t_rx + LATENCY + tau_back
    assert t_ack < t_k + TAU_MAX
    a.on_ack(1, t_ack, t_update)
    both_due(a, b, t_k + TAU_MAX - 0.01)             # nothing before t_k + tau_max
    assert a.block.estimate(1) == b.block.estimate(1) == 0.0
    both_due(a, b, t_k + TAU_MAX)
    want = g + V * (t_update - t_k)
    assert a.block.estimate(1) == b.block.estimate(1)
    assert a.block.estimate(1) == pytest.approx(want, abs=1e-12)
    assert a.pending is None and not a.resend and not a.send_due(want, EPS2)
    assert a.counts == b.counts == {"late": 0, "stale_ack": 0, "timeouts": 0, "resends": 0}


def test_tau_max_update_applied_at_a_later_tick_uses_the_update_time():
    """Both ends apply gamma(t_k) + v (t_k + tau_max - t_k) even when the first call at
    or after t_k + tau_max comes later (the value is that of the update instant)."""
    a, b = pair("tau_max")
    a.commit_send(1, 10.0, 1.0)
    a.on_ack(1, 3.0, b.on_state(1, 1.0, 10.0, 2.0))
    a.due_updates(5.8)
    b.due_updates(6.3)
    assert a.block.estimate(1) == b.block.estimate(1) == 10.0 + V * TAU_MAX


@pytest.mark.parametrize("t_k, tau_out, tau_back", [
    (2.0, 1.3, 0.4), (3.0, 1.25, 1.25), (0.30000000000000004, 2.0, 0.0), (50.1, 0.7, 0.7)])
def test_handshake_normal_exchange_both_ends_equal_when_back_not_slower(t_k, tau_out, tau_back):
    a, b = pair("handshake")
    g = 4.2
    a.commit_send(7, g, t_k)
    t_rx = t_k + tau_out
    t_update = b.on_state(7, t_k, g, t_rx)
    # j updates at t_k + 2 tau plus two control periods (reply latency, read latency)
    assert t_update == pytest.approx(t_k + 2 * tau_out + 2 * LATENCY, abs=1e-12)
    t_ack = t_rx + LATENCY + tau_back               # the reply leaves after the latency
    assert t_ack <= t_update + 1e-12
    both_due(a, b, t_ack)
    a.on_ack(7, t_ack, t_update)
    assert a.pending is None
    if t_ack < t_update - 1e-9:                     # i waits for the time the reply carries
        assert a.block.estimate(1) == 0.0
    both_due(a, b, t_update)
    want = g + V * (t_update - t_k)
    assert a.block.estimate(1) == b.block.estimate(1)
    assert b.block.estimate(1) == pytest.approx(want, abs=1e-12)
    assert a.block.estimate(2) == b.block.estimate(2) == 0.0


def test_handshake_slower_way_back_leaves_the_tau_tilde_residual():
    a, b = pair("handshake")
    t_k, g = 1.0, 3.0
    a.commit_send(1, g, t_k)
    t_update = b.on_state(1, t_k, g, t_k + 1.0)      # T_j = 1 + 2 + 0.2 = 3.2
    t_ack = t_k + 1.0 + LATENCY + 1.5                # 0.5 s slower back: arrives 3.6
    b.due_updates(t_update)
    a.on_ack(1, t_ack, t_update)                     # i updates on arrival
    assert a.block.estimate(1) == pytest.approx(g + V * (t_ack - t_k))
    assert b.block.estimate(1) == pytest.approx(g + V * (t_update - t_k))
    assert a.block.estimate(1) - b.block.estimate(1) == pytest.approx(V * (t_ack - t_update))


# ---- lost message ------------------------------------------------------------------

def test_tau_max_lost_message_resends_at_tau_max_without_update():
    a, _ = pair("tau_max")
    t_k = 3.0
    a.commit_send(1, 10.0, t_k)
    for t in np.arange(t_k, t_k + TAU_MAX - 0.05, 0.1):
        a.due_updates(float(t))
        assert not a.send_due(50.0, EPS2)            # pending: nothing more on this link
    a.due_updates(t_k + TAU_MAX)
    assert a.block.estimate(1) == 0.0                # not updated
    assert a.counts["resends"] == 1 and a.pending is None
    assert a.send_due(0.0, EPS2)                     # forced, although |0 - 0| < eps^2
    assert a.send_due(0.0, EPS2)
    a.commit_send(2, 0.0, t_k + TAU_MAX + 0.1)
    assert not a.resend and a.pending.seq == 2 and not a.send_due(0.0, EPS2)


def test_handshake_lost_message_no_resend_before_timeout():
    a, _ = pair("handshake")
    t_k = 3.0
    a.commit_send(1, 10.0, t_k)
    for t in np.arange(t_k, t_k + TIMEOUT - 0.05, 0.1):
        a.due_updates(float(t))
        assert not a.send_due(50.0, EPS2)
    assert a.counts["timeouts"] == 0
    a.due_updates(t_k + TIMEOUT)
    assert a.pending is None and a.counts["timeouts"] == 1 and a.block.estimate(1) == 0.0
    assert not a.send_due(0.5, EPS2)                 # no forced resend: only the trigger
    assert a.send_due(1.0, EPS2) and a.counts["resends"] == 0


# ---- lost reply ----------------------------------------------------------------------

def test_tau_max_lost_reply_only_receiver_updates():
    a, b = pair("tau_max")
    t_k, g = 10.0, 8.0
    a.commit_send(1, g, t_k)
    assert b.on_state(1, t_k, g, t_k + 1.0) == t_k + TAU_MAX
    both_due(a, b, t_k + TAU_MAX)
    assert b.block.estimate(1) == g + V * TAU_MAX    # j updates (the paper: only j)
    assert a.block.estimate(1) == 0.0                # i does not ...
    assert a.send_due(a.block.estimate(1), EPS2)     # ... and sends again at once
    assert a.counts["resends"] == 1


def test_handshake_lost_reply_sender_times_out():
    a, b = pair("handshake")
    t_k, g = 10.0, 8.0
    a.commit_send(1, g, t_k)
    t_update = b.on_state(1, t_k, g, t_k + 1.0)
    both_due(a, b, t_update)
    assert b.block.estimate(1) == pytest.approx(g + V * (t_update - t_k))
    assert a.pending is not None
    both_due(a, b, t_k + TIMEOUT)
    assert a.pending is None and a.counts["timeouts"] == 1 and a.block.estimate(1) == 0.0


# ---- late message ---------------------------------------------------------------------

@pytest.mark.parametrize("late_by", [0.0, 1e-6, 0.1, 30.0])
def test_tau_max_late_message_no_reply_no_update(late_by):
    a, b = pair("tau_max")
    t_k = 5.0
    assert b.on_state(1, t_k, 9.0, t_k + TAU_MAX + late_by) is None
    assert b.counts["late"] == 1 and b.scheduled == []
    b.due_updates(t_k + 100.0)
    assert b.block.estimate(1) == 0.0


def test_tau_max_just_in_time_message_is_accepted():
    _, b = pair("tau_max")
    assert b.on_state(1, 5.0, 9.0, 5.0 + TAU_MAX - 1e-3) == 5.0 + TAU_MAX
    assert b.counts["late"] == 0


def test_late_message_through_coordinator_sends_no_reply():
    c = Coordinator(2, {1: (2,), 2: (1,)}, params("tau_max"), SP, {1: 0.0, 2: 0.0})
    c.receive_state(1, 1, 0.0, 5.0, TAU_MAX + 0.2)
    assert c.take_replies() == [] and c.protocols[1].counts["late"] == 1
    c.receive_state(1, 2, 10.0, 5.0, 10.0 + 1.0)
    assert c.take_replies() == [(1, 2, 10.0 + TAU_MAX)]
    assert c.take_replies() == []                    # taken once


# ---- duplicate and reordered replies -------------------------------------------------

def test_tau_max_reply_for_older_seq_is_stale():
    a, b = pair("tau_max")
    a.commit_send(1, 10.0, 0.0)
    t1 = b.on_state(1, 0.0, 10.0, 2.0)              # j got seq 1, reply will be late
    both_due(a, b, TAU_MAX)                          # i: no reply by tau_max -> resend
    assert a.resend
    a.commit_send(2, 16.0, TAU_MAX + 0.1)
    a.on_ack(1, TAU_MAX + 0.5, t1)                   # the old reply arrives now
    assert a.counts["stale_ack"] == 1 and not a.pending.acked
    a.due_updates(TAU_MAX + 0.1 + TAU_MAX)           # seq 2 got no reply: resend, no update
    assert a.counts["resends"] == 2 and a.block.estimate(1) == 0.0


def test_tau_max_duplicate_reply_after_update_changes_nothing():
    a, b = pair("tau_max")
    a.commit_send(1, 10.0, 0.0)
    t1 = b.on_state(1, 0.0, 10.0, 1.0)
    a.on_ack(1, 2.0, t1)
    a.on_ack(1, 2.5, t1)                             # duplicate before the update: same
    assert a.counts["stale_ack"] == 0
    a.due_updates(TAU_MAX)
    before = snapshot(a)
    a.on_ack(1, TAU_MAX + 1.0, t1)                   # duplicate after the update
    a.due_updates(TAU_MAX + 2.0)
    after = snapshot(a)
    assert after[4] == before[4] and after[0] is None and after[2] == []
    assert a.counts["stale_ack"] == 1


def test_handshake_duplicate_and_reordered_replies():
    a, b = pair("handshake")
    a.commit_send(1, 10.0, 0.0)
    b.on_state(1, 0.0, 10.0, 1.0)                    # reply of seq 1 will come too late
    a.due_updates(TIMEOUT)                           # i times out ...
    a.commit_send(2, 12.0, TIMEOUT + 0.1)            # ... and the trigger sends seq 2
    t2 = b.on_state(2, TIMEOUT + 0.1, 12.0, TIMEOUT + 0.6)
    a.on_ack(1, TIMEOUT + 0.7, 2.1)                  # the reply to seq 1, reordered
    assert a.counts["stale_ack"] == 1 and a.pending.seq == 2 and a.scheduled == []
    a.on_ack(2, TIMEOUT + 1.2, t2)
    both_due(a, b, t2)
    est = a.block.estimate(1)
    assert est == pytest.approx(12.0 + V * (t2 - TIMEOUT - 0.1))
    a.on_ack(2, t2 + 0.3, t2)                        # duplicate after the update
    a.due_updates(t2 + 1.0)
    assert a.block.estimate(1) == est and a.counts["stale_ack"] == 2 and a.scheduled == []


# ---- queries do not change state --------------------------------------------------------

@pytest.mark.parametrize("kind", ["handshake", "tau_max"])
def test_send_due_is_a_query_and_commit_sets_pending(kind):
    a, _ = pair(kind)
    before = snapshot(a)
    assert a.send_due(5.0, EPS2) is True and a.send_due(5.0, EPS2) is True
    assert a.send_due(0.5, EPS2) is False and a.send_due(0.5, EPS2) is False
    assert snapshot(a) == before and a.pending is None
    a.commit_send(3, 5.0, 1.0)
    assert (a.pending.seq, a.pending.gamma, a.pending.t_send, a.pending.acked) == (3, 5.0, 1.0,
                                                                                   False)
    assert a.block.estimate(1) == 0.0                # commit does not update the estimate
    for g in (5.0, 50.0, -50.0):
        assert a.send_due(g, EPS2) is False          # nothing while a message is pending
    mid = snapshot(a)
    a.send_due(50.0, EPS2)
    assert snapshot(a) == mid


def test_forced_resend_is_the_only_send_while_not_idle():
    a, _ = pair("tau_max")
    a.commit_send(1, 2.0, 0.0)
    a.due_updates(TAU_MAX)
    assert a.resend and a.pending is None
    s = snapshot(a)
    assert a.send_due(0.0, 1e6) and snapshot(a) == s  # forced whatever the threshold


# ---- through the Coordinator ---------------------------------------------------------------

NB2 = {1: (2,), 2: (1,)}
DT_US = 100_000


def params(protocol, tau_max=TAU_MAX, eps=0.5, timeout=TIMEOUT):
    return CoordinationParams("event", 0.05, eps, protocol=protocol, tau_max_s=tau_max,
                              handshake_timeout_s=timeout, reply_latency_s=LATENCY)


def test_protocols_need_event_mode_and_per_link():
    with pytest.raises(ValueError):
        CoordinationParams("continuous", 0.05, 1.0, protocol="tau_max")
    with pytest.raises(ValueError):
        CoordinationParams("event", 0.05, 1.0, estimator="fleet", protocol="handshake")


def run_pair(protocol, seed, ticks, delay_out, delay_back, speeds=(1.3, 1.15), loss=0.0,
             loss_until=None):
    """Two coordinators in lockstep at 10 Hz, in the node's order per tick: apply_due,
    receive what is due, advance, then send (stamped t_k+1) and reply. A message
    stamped t with delay d is handled at the first tick at or after t + d.

    ``delay_out(rng)`` draws a STATE message's delay; ``delay_back(rng, d_out)`` the
    delay of the reply to a message that took d_out; each message is lost with
    probability ``loss`` (until tick ``loss_until``, if given). Yields (tick,
    coordinators, gammas, events) after the receive phase of each tick."""
    g = np.random.default_rng(seed)
    cs = {i: Coordinator(i, NB2, params(protocol), SP, {1: 0.0, 2: 0.0}) for i in (1, 2)}
    gam = {1: 0.0, 2: 0.0}
    seq = {1: 0, 2: 0}
    flight = []          # (due_us, order, kind, src, dst, fields)
    out_delay = {}       # (src, seq) -> delay of that STATE message [us]
    events = {"states": 0, "acks": 0, "sent": []}   # sent: (src, seq, t_send, gamma)
    for tick in range(ticks):
        t_us = tick * DT_US
        t = t_us * 1e-6
        for c in cs.values():
            c.apply_due(t)
        flight, states, acks = deliver_due(flight, t_us, cs, t)
        events["states"] += states
        events["acks"] += acks
        yield tick, cs, gam, events
        for c in cs.values():
            c.advance(DT_US * 1e-6)
        for i in (1, 2):
            gam[i] += speeds[i - 1] * DT_US * 1e-6
        t_next_us = t_us + DT_US
        t_next = t_next_us * 1e-6
        p_loss = loss if loss_until is None or tick < loss_until else 0.0
        for i, c in cs.items():
            sends = []
            for dst in c.sends_due(gam[i], tick + 1):
                seq[i] += 1
                sends.append((dst, seq[i]))
                d = round(delay_out(g) * 1e6)
                out_delay[(i, seq[i])] = d
                events["sent"].append((i, seq[i], t_next, gam[i]))
                if g.random() >= p_loss:
                    flight.append((t_next_us + d, len(flight) + 10**9 * tick, "state", i, dst,
                                   (seq[i], t_next, gam[i])))
            if sends:
                c.commit_sends(sends, gam[i], t_next)
            for dst, acked, t_update in c.take_replies():
                d = round(delay_back(g, out_delay[(dst, acked)] * 1e-6) * 1e6)
                if g.random() >= p_loss:
                    flight.append((t_next_us + d, len(flight) + 10**9 * tick, "ack", i, dst,
                                   (acked, t_update)))


def assert_blocks_equal(cs):
    (j1, own1, nb1), = cs[1].block_estimates()
    (j2, own2, nb2), = cs[2].block_estimates()
    assert j1 == 2 and j2 == 1
    assert own1 == nb2 and nb1 == own2               # exactly, not approximately


@pytest.mark.parametrize("seed", range(6))
def test_coordinators_tau_max_blocks_stay_equal_random_delays(seed):
    """Property: every delay below tau_max / 2 each way (less the reply's latency of one
    control period and the rounding up to a tick), no loss: both ends' link blocks are
    exactly equal at every tick, and every message sent at t_k has set both ends'
    estimate to gamma(t_k) + v_bar (tau_max) at the tick of t_k + tau_max."""
    tau = TAU_MAX
    draw = lambda g: g.uniform(0.0, tau / 2 - 0.15)   # <= 2.1 s once rounded up to a tick
    back = lambda g, d_out: g.uniform(0.0, tau / 2 - 0.15)
    checked = 0
    for tick, cs, gam, ev in run_pair("tau_max", seed, 2000, draw, back):
        assert_blocks_equal(cs)
        for src, _, t_send, g in ev["sent"]:
            if round((t_send + tau) * 10) == tick:       # the update tick of that message
                j = 3 - src
                assert cs[src].blocks[j].estimate(src) == g + V * ((t_send + tau) - t_send)
                checked += 1
    assert ev["states"] >= 40 and ev["acks"] >= ev["states"] - 2
    assert checked >= len(ev["sent"]) - 4 and checked >= 40
    for c in cs.values():
        assert c.protocols[3 - c.own].counts == {"late": 0, "stale_ack": 0, "timeouts": 0,
                                                 "resends": 0}


def handshake_back_not_slower(seed):
    draw = lambda g: g.uniform(0.0, 2.0)
    back = lambda g, d_out: g.uniform(0.0, 1.0) * d_out   # never slower than the way out
    return run_pair("handshake", seed, 1500, draw, back)


def block_gap(cs):
    (_, own1, nb1), = cs[1].block_estimates()
    (_, own2, nb2), = cs[2].block_estimates()
    return max(abs(own1 - nb2), abs(nb1 - own2))


@pytest.mark.parametrize("seed", range(3))
def test_coordinators_handshake_blocks_equal_up_to_rounding_when_back_not_slower(seed):
    worst = 0.0
    for tick, cs, gam, ev in handshake_back_not_slower(seed):
        worst = max(worst, block_gap(cs))
    assert worst < 1e-9                              # see the exact version below
    assert ev["states"] >= 30 and ev["acks"] >= ev["states"] - 2
    assert all(c.protocols[3 - c.own].counts["timeouts"] == 0 for c in cs.values())


def test_coordinators_handshake_blocks_exactly_equal_when_back_not_slower():
    for tick, cs, gam, ev in handshake_back_not_slower(0):
        assert block_gap(cs) == 0.0, tick


def test_handshake_equal_delays_meet_exactly():
    a, b = pair("handshake")
    t_k, g = 2.0, 4.2
    a.commit_send(1, g, t_k)
    t_update = b.on_state(1, t_k, g, t_k + 1.3)
    t_ack = t_k + 1.3 + LATENCY + 1.3
    a.on_ack(1, t_ack, t_update)
    both_due(a, b, max(t_ack, t_update))
    assert a.block.estimate(1) == b.block.estimate(1)


@pytest.mark.parametrize("seed", range(3))
def test_coordinators_tau_max_with_loss_diverge_then_reconverge(seed):
    """With 30 % loss the ends do diverge (the paper's receiver-only update: j updated,
    i did not and resends); once the losses stop, the blocks become equal again."""
    draw = lambda g: g.uniform(0.0, TAU_MAX / 2 - 0.15)
    gaps = []
    for tick, cs, gam, ev in run_pair("tau_max", seed, 4000, draw, lambda g, d: draw(g),
                                      loss=0.3, loss_until=2000):
        gaps.append(block_gap(cs))
    gaps = np.array(gaps)
    assert gaps[:2000].max() > 1.0                   # real divergence while losing
    assert gaps[3500:].max() == 0.0                  # equal again, exactly
    assert sum(c.protocols[3 - c.own].counts["resends"] for c in cs.values()) > 10

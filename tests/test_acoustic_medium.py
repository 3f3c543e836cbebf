"""The acoustic medium (comms/acoustic_medium.py), driven directly with synthetic
positions: TDMA slots, ALOHA collisions and capture, half duplex, propagation, order
independence, accounting; its frames (comms/acoustic_frames.py)."""
from __future__ import annotations

import dataclasses

import math
import random

import numpy as np
import pytest

from comms import acoustic_physics as phys
from comms.acoustic_frames import (COMPACT_SIZE, FrameError, decode_frame, encode_frame,
                                   frame_bytes, unwrap16)
from comms.acoustic_medium import AcousticMedium, AcousticSettings
from comms.messages import ACK, STATE, WIRE_SIZE, GammaMessage, decode, encode
from comms.modem_profiles import modem
from runtime.config_acoustic import FRAME_BYTES

DT_US = 100_000
NEAR = {1: (0.0, 0.0), 2: (100.0, 0.0), 3: (0.0, 100.0)}


def make(mac="aloha", capture="sinr", positions=NEAR, recipients=None, order=(1, 2, 3),
         slot_s=4.0, guard_s=1.0, name="micromodem_fsk"):
    ids = tuple(sorted(positions))
    recipients = recipients or {i: tuple(j for j in ids if j != i) for i in ids}
    rngs = {(s, d): np.random.default_rng([7, s, d]) for s in ids for d in recipients[s]}
    settings = AcousticSettings(modem(name), mac, tuple(order), slot_s, guard_s, "compact", capture)
    return AcousticMedium(recipients, ids, rngs, settings, lambda t_s: positions)


def send(medium, sender, seq, t_s, gamma=1.0, kind=STATE, dst=0, ack_sender=0, ack_seq=0):
    msg = GammaMessage(sender, seq, t_s, gamma, kind, ack_sender, ack_seq, dst)
    medium.submit(sender, seq, kind, round(t_s * 1e6), encode(msg), dst=dst)


def run_until(medium, t_end_s, t_from_s=0.0):
    """Release every tick from ``t_from_s`` to ``t_end_s``; the deliveries in order."""
    out = []
    for k in range(round(t_from_s * 1e6) // DT_US, round(t_end_s * 1e6) // DT_US + 1):
        out += [(k, d, p) for d, p in medium.release(k * DT_US)]
    return out


def fates(medium, src=None, dst=None):
    return [r.fate for r in medium.sorted_ledger()
            if (src is None or r.src == src) and (dst is None or r.dst == dst)]


def air_us(medium):
    return medium.airtime_us


# ---- TDMA ------------------------------------------------------------------------------

def test_tdma_frames_never_overlap_and_start_exactly_at_their_senders_slots():
    m = make("tdma")
    rnd = random.Random(3)
    seq = {1: 0, 2: 0, 3: 0}
    for k in range(1, 3000):
        for i in rnd.sample((1, 2, 3), 3):
            if rnd.random() < 0.05:
                seq[i] += 1
                kind = ACK if rnd.random() < 0.2 else STATE
                dst = rnd.choice([j for j in (1, 2, 3) if j != i]) if kind == ACK else 0
                send(m, i, seq[i], k * 0.1, kind=kind, dst=dst, ack_sender=dst,
                     ack_seq=seq.get(dst, 0))
        m.release(k * DT_US)
    every = sorted((s, e, i) for i, tx in m.acct.tx.items() for s, e in tx)
    assert len(every) > 50
    for (s0, e0, _), (s1, _, _) in zip(every, every[1:]):
        assert e0 <= s1                       # no two transmissions overlap
    slot = round(4e6)
    for s, e, i in every:
        assert s % (3 * slot) == (i - 1) * slot   # exactly a slot start of its owner
        assert e - s + round(1e6) <= slot          # airtime + guard fit
    for r in m.sorted_ledger():
        if r.fate == "delivered":     # started at or after its submission
            start = r.t_deliver - m.airtime_us * 1e-6 - 100.0 / 1500.0
            assert start >= r.t_send - 1e-6
    assert "dropped:replaced" in fates(m)


def test_tdma_a_newer_state_replaces_the_waiting_one():
    m = make("tdma")
    send(m, 1, 1, 0.1, gamma=1.0)      # vehicle 1's next slot starts at 12 s
    m.release(DT_US)
    send(m, 1, 2, 1.0, gamma=2.0)
    run_until(m, 20.0, 0.2)
    assert fates(m, src=1) == ["dropped:replaced"] * 2 + ["delivered"] * 2
    delivered = [r for r in m.sorted_ledger() if r.fate == "delivered"]
    assert all(r.seq == 2 for r in delivered)
    assert delivered[0].t_deliver == pytest.approx(12.0 + m.airtime_us * 1e-6 + 100 / 1500, abs=1e-6)


def test_acks_are_replaced_only_by_a_newer_answer_to_the_same_vehicle():
    m = make("tdma")
    send(m, 1, 1, 0.1, kind=ACK, dst=2, ack_sender=2, ack_seq=5)
    send(m, 1, 2, 0.2, kind=ACK, dst=3, ack_sender=3, ack_seq=9)   # another dst: kept
    send(m, 1, 3, 0.3, kind=STATE)                                  # a STATE: no ACK replaced
    send(m, 1, 4, 0.4, kind=ACK, dst=2, ack_sender=2, ack_seq=6)   # replaces seq 1
    run_until(m, 60.0)
    by_seq = {(r.seq, r.dst): r.fate for r in m.sorted_ledger()}
    assert by_seq[(1, 2)] == "dropped:replaced"
    assert by_seq[(2, 3)] == by_seq[(4, 2)] == "delivered"
    assert by_seq[(3, 2)] == by_seq[(3, 3)] == "delivered"


# ---- ALOHA, capture, half duplex --------------------------------------------------------

def test_aloha_overlapping_receptions_collide_without_capture():
    pos = {1: (0.0, 0.0), 2: (100.0, 0.0), 3: (-100.0, 0.0)}
    m = make("aloha", "none", pos, recipients={1: (2, 3), 2: (1,), 3: (1,)})
    send(m, 2, 1, 1.0)
    send(m, 3, 1, 1.5)
    run_until(m, 10.0)
    assert fates(m, dst=1) == ["dropped:collided", "dropped:collided"]
    assert m.acoustic_summary(10.0)["collisions"] == 2


def test_aloha_frames_apart_in_time_do_not_collide():
    pos = {1: (0.0, 0.0), 2: (100.0, 0.0), 3: (-100.0, 0.0)}
    m = make("aloha", "none", pos, recipients={1: (2, 3), 2: (1,), 3: (1,)})
    send(m, 2, 1, 1.0)
    send(m, 3, 1, 1.0 + air_us(m) * 1e-6 + 0.2)
    run_until(m, 10.0)
    signal = phys.received_level_db(m.cfg.modem.source_level_db, 100.0, m.cfg.modem.carrier_khz)
    assert m.frame_error(signal - m.noise_db) < 1e-6   # so the draw cannot lose them
    assert fates(m, dst=1) == ["delivered", "delivered"]


def test_with_sinr_capture_a_strong_near_frame_survives_a_weak_far_one():
    pos = {1: (0.0, 0.0), 2: (10.0, 0.0), 3: (-3000.0, 0.0)}
    m = make("aloha", "sinr", pos, recipients={1: (2, 3), 2: (1,), 3: (1,)})
    send(m, 3, 1, 1.0)
    send(m, 2, 1, 1.0 + 3000 / 1500)     # its reception at 1 starts with the far one's
    run_until(m, 10.0)
    mod = m.cfg.modem
    near, far = (phys.received_level_db(mod.source_level_db, r, mod.carrier_khz) for r in (10, 3000))
    sinr_near = near - phys.power_to_db(phys.db_to_power(m.noise_db) + phys.db_to_power(far))
    assert m.frame_error(sinr_near) < 1e-6 and m.frame_error(far - near) > 1 - 1e-6
    by_src = {r.src: r.fate for r in m.sorted_ledger() if r.dst == 1}
    assert by_src == {2: "delivered", 3: "dropped:collided"}


def test_with_sinr_capture_frames_at_equal_power_collide_below_the_threshold():
    """Two frames reaching vehicle 1 at equal power (SINR 0 dB): both lost at the default
    8 dB threshold, though FSK's Eb/N0 (SINR + 17 dB) alone would pass them; with a
    threshold below 0 dB the SINR draw decides, and passes them."""
    pos = {1: (0.0, 0.0), 2: (100.0, 0.0), 3: (-100.0, 0.0)}
    recipients = {1: (2, 3), 2: (1,), 3: (1,)}
    for threshold, fate in ((8.0, "dropped:collided"), (-3.0, "delivered")):
        m = make("aloha", "sinr", pos, recipients=recipients)
        m.cfg = dataclasses.replace(m.cfg, capture_threshold_db=threshold)
        send(m, 2, 1, 1.0)
        send(m, 3, 1, 1.5)
        run_until(m, 10.0)
        assert m.frame_error(0.0) < 1e-6   # the draw alone would pass both
        assert fates(m, dst=1) == [fate, fate], threshold
        assert m.acoustic_summary(10.0)["collisions"] == (2 if fate != "delivered" else 0)


def test_a_modem_transmitting_while_a_frame_reaches_it_gets_nothing():
    m = make("aloha")
    send(m, 1, 1, 1.0)
    send(m, 2, 1, 1.5)
    run_until(m, 10.0)
    assert {(r.src, r.dst): r.fate for r in m.sorted_ledger()
            if {r.src, r.dst} == {1, 2}} == {(1, 2): "dropped:half_duplex",
                                            (2, 1): "dropped:half_duplex"}


# ---- propagation --------------------------------------------------------------------------

def test_delivery_is_start_plus_range_over_c_plus_airtime():
    pos = {1: (0.0, 0.0), 2: (750.0, 0.0)}
    m = make("aloha", positions=pos, order=(1, 2))
    send(m, 1, 1, 1.0)
    out = run_until(m, 10.0)
    (rec,) = m.sorted_ledger()
    assert rec.fate == "delivered"
    assert rec.t_deliver == pytest.approx(1.0 + 750.0 / 1500.0 + m.cfg.modem.airtime_s(COMPACT_SIZE))
    assert [d for _, d, _ in out] == [2]
    assert m.next_due_us() is None


def test_far_beyond_range_frames_fail_as_snr():
    pos = {1: (0.0, 0.0), 2: (50_000.0, 0.0)}
    m = make("aloha", positions=pos, order=(1, 2))
    for n in range(5):
        send(m, 1, n + 1, 1.0 + 10 * n)
    run_until(m, 100.0)
    assert fates(m) == ["dropped:snr"] * 5


# ---- determinism -------------------------------------------------------------------------

@pytest.mark.parametrize("mac", ["tdma", "aloha"])
def test_the_ledger_does_not_depend_on_the_order_senders_reach_the_router(mac):
    rnd = random.Random(11)
    rate = 0.08 if mac == "tdma" else 0.03   # ALOHA: sparse enough that some frames get through
    plan = []   # per tick: [(sender, seq, kind, dst, gamma)]
    seq = {1: 0, 2: 0, 3: 0}
    for k in range(1, 1500):
        tick = []
        for i in (1, 2, 3):
            for _ in range(2 if rnd.random() < 0.05 else 1):
                if rnd.random() < rate:
                    seq[i] += 1
                    tick.append((i, seq[i], STATE, 0, rnd.uniform(0, 100)))
        plan.append((k, tick))

    def play(shuffle_seed):
        shuffle = random.Random(shuffle_seed)
        m = make(mac)
        out = []
        for k, tick in plan:
            by_sender = {i: [t for t in tick if t[0] == i] for i in (1, 2, 3)}
            queues = [list(v) for v in by_sender.values() if v]
            while queues:   # interleave senders at random, each one's own order kept
                q = shuffle.choice(queues)
                i, s, kind, dst, g = q.pop(0)
                send(m, i, s, k * 0.1, gamma=g, kind=kind, dst=dst)
                queues = [q for q in queues if q]
            out += m.release(k * DT_US)
        return [r.as_dict() for r in m.sorted_ledger()], out, m.acoustic_summary(150.0)

    a, b = play(1), play(2)
    assert a == b
    expected = {"delivered", "dropped:replaced"} | ({"dropped:collided"} if mac == "aloha" else set())
    assert expected <= {r["fate"] for r in a[0]}


# ---- accounting -----------------------------------------------------------------------------

def test_energy_airtime_and_utilization_equal_the_hand_computation():
    pos = {1: (0.0, 0.0), 2: (150.0, 0.0)}
    m = make("aloha", positions=pos, order=(1, 2))
    send(m, 1, 1, 1.0)
    run_until(m, 10.0)
    mod, air = m.cfg.modem, m.cfg.modem.airtime_s(COMPACT_SIZE)
    s = m.acoustic_summary(10.0)
    assert s["airtime_s"] == pytest.approx(air)
    assert s["channel_utilization"] == pytest.approx(air / 10.0)
    v1, v2 = s["per_vehicle"]["1"], s["per_vehicle"]["2"]
    assert v1["energy_j"] == pytest.approx(mod.tx_power_w * air + mod.idle_power_w * (10 - air))
    assert v2["energy_j"] == pytest.approx(mod.rx_power_w * air + mod.idle_power_w * (10 - air))
    assert s["energy_j"] == pytest.approx(v1["energy_j"] + v2["energy_j"])
    assert (s["frames_sent"], s["frames_delivered"], v2["receive_s"]) == (1, 1, pytest.approx(air))
    assert set(s) >= {"modem", "mac", "frame_bytes", "airtime_s", "channel_utilization",
                      "collisions", "energy_j", "frames_sent", "frames_delivered", "losses",
                      "per_vehicle"}


def test_utilization_stays_at_most_one_under_a_flood():
    m = make("aloha")
    for k in range(1, 600):
        for i in (1, 2, 3):
            send(m, i, k, k * 0.1)
        m.release(k * DT_US)
    s = m.acoustic_summary(60.0)
    assert 0.9 < s["channel_utilization"] <= 1.0
    assert s["losses"]["replaced"] > 0 and m.min_delay_us() == 0


# ---- frames -------------------------------------------------------------------------------

def test_compact_frames_fit_the_micromodem_and_quantise_within_half_a_unit():
    assert frame_bytes("compact") == COMPACT_SIZE == FRAME_BYTES["compact"] <= 32
    assert frame_bytes("full") == WIRE_SIZE == FRAME_BYTES["full"]
    rnd = random.Random(5)
    for _ in range(2000):
        g, t = rnd.uniform(-5000, 5000), rnd.uniform(0, 1e5)
        msg = GammaMessage(2, 70_000, t, g, STATE, 0, 0, 0)
        back = decode_frame(encode_frame(msg), "compact", lambda i: 69_990)
        assert abs(back.gamma - g) <= 0.5e-3 + 1e-12 and abs(back.t_send - t) <= 0.5e-3 + 1e-9
        assert back.seq == 70_000
        ack = GammaMessage(1, 3, t, t + 1.25, ACK, 2, 70_001, 2)
        back = decode_frame(encode_frame(ack), "compact", lambda i: 70_005 if i == 2 else 3)
        assert abs(back.gamma - (t + 1.25)) <= 0.5e-3 + 1e-9
        assert (back.ack_sender, back.ack_seq, back.dst) == (2, 70_001, 2)
    full = GammaMessage(1, 123456, 1.0 / 3.0, math.pi, STATE)
    assert decode_frame(encode_frame(full, "full"), "full", lambda i: 0) == full


def test_a_corrupted_compact_frame_is_refused_and_seq_unwraps():
    frame = bytearray(encode_frame(GammaMessage(1, 5, 1.0, 2.0)))
    frame[6] ^= 0x10
    with pytest.raises(FrameError):
        decode_frame(bytes(frame), "compact", lambda i: 0)
    assert unwrap16(3, 65_534) == 65_539 and unwrap16(65_535, 2) == 65_535 and unwrap16(7, 0) == 7


def test_the_medium_delivers_what_the_frame_carries():
    pos = {1: (0.0, 0.0), 2: (50.0, 0.0)}
    m = make("aloha", positions=pos, order=(1, 2))
    send(m, 1, 1, 1.0, gamma=12.34567)
    (_, dst, payload), = run_until(m, 10.0)
    assert decode(payload).gamma == pytest.approx(12.346, abs=1e-12)

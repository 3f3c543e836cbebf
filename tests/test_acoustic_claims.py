"""The paper's claims re-measured over acoustic TDMA: configs/examples/acoustic-tdma.toml
(the paper's fleet, Micro-Modem FSK, 18-byte frames of 2.1 s, 4 s slots: a 12 s cycle),
full length (520 s), seed 1, in process. Seven runs, ~12 s.

Measured (seed 1): Strategy II event-triggered: formation rms 5.32 m, pf_distance_sum rms
14.6 m, xi_final 4.49 m, 35 frames, 73.5 s airtime, 3.91 kJ; Strategy I: 3.90 m, 23.0 m,
no message; Strategy II periodic at the paper's 10 Hz (so every slot carries a frame):
3.35 m, 14.5 m, xi_final 0.34 m, 130 frames, 270.9 s, 13.7 kJ; Strategy II over the
ideal per-link channel: formation rms 3.10 m, xi_final 0.05 m."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from tools.acoustic_study import protocol_overrides  # noqa: E402
from tools.estimator_table import simulate_metrics  # noqa: E402

TDMA = ROOT / "configs" / "examples" / "acoustic-tdma.toml"
LINKS = ROOT / "configs" / "paper" / "strategy2-event.toml"
PERIODIC = ["coordination.mode=periodic", "coordination.periodic_rate_hz=10.0"]
SLOT_S, DURATION_S, AIRTIME_S = 4.0, 520.0, 2.1
POWER = {"tx": 50.0, "rx": 0.158, "idle": 0.158}    # micromodem_fsk [W]


@pytest.fixture(scope="module")
def runs():
    todo = {"s2": (TDMA, []), "s1": (TDMA, ["outer_loop.strategy=1"]),
            "s2_periodic": (TDMA, PERIODIC),
            "s2_links": (LINKS, []),
            # a medium that loses every frame (source level 100 dB in a 30 m/s gale: SNR ~ -20 dB)
            "s2_deaf": (TDMA, ["channel.acoustic.source_level_db=100",
                               "channel.acoustic.wind_mps=30", "channel.acoustic.shipping=1"]),
            "s1_periodic": (TDMA, ["outer_loop.strategy=1", *PERIODIC]),
            # the Sec. 4.3 handshake timed to the 12 s cycle (tools/acoustic_study.py)
            "s2_handshake": (TDMA, protocol_overrides("handshake", 3 * SLOT_S, AIRTIME_S))}
    return {k: simulate_metrics(p, 1, ov) for k, (p, ov) in todo.items()}


def test_strategy2_follows_the_paths_better_than_strategy1_under_tdma(runs):
    """Fig. 4's path-following claim survives TDMA, with either scheme; Strategy I's
    targets never separate (no message), so the medium cannot help or hurt it."""
    s1 = runs["s1"]
    assert s1["acoustic"]["frames_sent"] == 0 and s1["broadcasts_total"] == 0
    for k in ("s2", "s2_periodic"):
        assert runs[k]["pf_distance_sum_rms_m"] < 0.75 * s1["pf_distance_sum_rms_m"], k
        assert runs[k]["acoustic"]["frames_sent"] > 0, k


def test_formation_claim_holds_every_slot_but_not_event_triggered_under_fsk_tdma(runs):
    """Fig. 4's formation claim (Strategy II below Strategy I in formation_error_rms_m)
    holds over the ideal channel and over TDMA when every slot carries a gamma; with
    event-triggering it is lost: the trigger resets its own estimate at every broadcast,
    the medium keeps one frame per 12 s cycle (the rest replaced), so the two ends'
    estimates drift apart. An instant medium would keep the claim."""
    s1 = runs["s1"]["formation_error_rms_m"]
    assert runs["s2_links"]["formation_error_rms_m"] < s1
    assert runs["s2_periodic"]["formation_error_rms_m"] < s1
    assert runs["s2"]["formation_error_rms_m"] > s1
    assert runs["s2"]["formation_error_rms_m"] > runs["s2_links"]["formation_error_rms_m"] + 1.0
    ac = runs["s2"]["acoustic"]
    assert ac["frames_replaced"] > ac["frames_sent"]            # most broadcasts never air
    assert runs["s2"]["broadcasts_total"] == ac["frames_sent"] + ac["frames_replaced"]


def test_event_triggered_uses_far_less_airtime_and_energy_than_periodic(runs):
    ev, per = runs["s2"]["acoustic"], runs["s2_periodic"]["acoustic"]
    assert ev["airtime_s"] < 0.35 * per["airtime_s"]            # 73.5 s vs 270.9 s
    assert ev["energy_j"] < 0.35 * per["energy_j"]              # 3.9 kJ vs 13.7 kJ
    # periodic at 10 Hz is every slot: one frame per 4 s slot, the rest replaced
    assert abs(per["frames_sent"] - DURATION_S / SLOT_S) <= 1
    assert runs["s2_periodic"]["broadcasts_total"] > 100 * per["frames_sent"]
    for ac in (ev, per):
        assert ac["frame_airtime_s"] == pytest.approx(AIRTIME_S)
        # whole frames; a frame launched at the final tick (t = 520 s) is counted in
        # frames_sent while its airtime lies after the run's end (clipped)
        frames_on_air = ac["airtime_s"] / AIRTIME_S
        assert frames_on_air == pytest.approx(round(frames_on_air))
        assert 0 <= ac["frames_sent"] - round(frames_on_air) <= 1
        assert ac["collisions"] == 0 and ac["losses"]["half_duplex"] == 0   # TDMA, 100 m
        energy = 0.0
        for v in ac["per_vehicle"].values():
            t_tx, t_rx = v["airtime_s"], v["receive_s"]
            energy += (POWER["tx"] * t_tx + POWER["rx"] * t_rx
                       + POWER["idle"] * (DURATION_S - t_tx - t_rx))
        assert ac["energy_j"] == pytest.approx(energy, rel=1e-6)


def test_coordination_stays_bounded_under_tdma(runs):
    """Measured xi_final: 4.49 m event-triggered, 0.34 m every slot; bounds with ~30 %
    margin. Losing every frame is far worse, so the bounds measure what the medium
    delivers."""
    assert runs["s2"]["coordination_error_final"] <= 6.0
    assert runs["s2"]["formation_error_final_m"] <= 3.0
    assert runs["s2_periodic"]["coordination_error_final"] <= 0.6
    deaf = runs["s2_deaf"]
    assert deaf["acoustic"]["frames_delivered"] == 0
    assert deaf["acoustic"]["losses"]["snr"] > 0
    assert deaf["coordination_error_final"] > 2 * runs["s2"]["coordination_error_final"]
    # Strategy I periodic sends every slot too, and stays coordinated (targets together)
    assert runs["s1_periodic"]["coordination_error_final"] <= 0.6


def test_with_the_handshake_timed_to_the_cycle_both_claims_hold_under_tdma(runs):
    """The delays of TDMA are what Sec. 4.3's protocols are for: with the handshake timed
    to the 12 s cycle, event-triggered Strategy II beats Strategy I in formation and in
    path following again, coordinated, with about a third of every slot's airtime and
    energy. Measured (seed 1): formation rms 3.69 m against 3.90 m, xi_final 0.26 m,
    44 frames, 92.4 s, 4.85 kJ (every slot: 129 frames, 270.9 s, 13.7 kJ)."""
    hs, s1, per = runs["s2_handshake"], runs["s1"], runs["s2_periodic"]
    assert hs["formation_error_rms_m"] < s1["formation_error_rms_m"]
    assert hs["formation_error_rms_m"] < runs["s2"]["formation_error_rms_m"] - 1.0
    assert hs["pf_distance_sum_rms_m"] < 0.75 * s1["pf_distance_sum_rms_m"]
    assert hs["coordination_error_final"] < 0.1 * runs["s2"]["coordination_error_final"]
    assert hs["acoustic"]["airtime_s"] < 0.45 * per["acoustic"]["airtime_s"]
    assert hs["acoustic"]["energy_j"] < 0.45 * per["acoustic"]["energy_j"]

"""The paper's Sec. 6 claims on the full lawn-mower scenario, seeds 1-3."""
from __future__ import annotations

import pytest

from conftest import run_paper

SEEDS = (1, 2, 3)


@pytest.mark.parametrize("seed", SEEDS)
def test_strategy2_beats_strategy1_fig4(paper_runs, seed):
    s1, s2 = paper_runs["strategy1-event", seed], paper_runs["strategy2-event", seed]
    assert s2["formation_error_rms_m"] < s1["formation_error_rms_m"]
    assert s2["pf_distance_sum_rms_m"] < s1["pf_distance_sum_rms_m"]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", ["strategy1-event", "strategy2-event"])
def test_path_following_and_current_converge(paper_runs, name, seed):
    m = paper_runs[name, seed]
    assert m["pf_error_final_m"] < 0.5           # ||e - delta|| -> small (Props. 3-4)
    assert m["current_error_final_mps"] < 0.03   # observer (6) finds the current


@pytest.mark.parametrize("seed", SEEDS)
def test_event_triggered_formation_close_to_continuous(paper_runs, seed):
    """The coordination goals at eps^2 = 1 m (were 0.5 m and 2 eps^2 with the old per_link
    blocks, whose dead zone left xi at 0.56-0.81): formation within 0.3 m of
    continuous communication's, xi within 0.3, as the full eq. (14) gets."""
    ev = paper_runs["strategy2-event", seed]["formation_error_final_m"]
    co = paper_runs["strategy2-continuous", seed]["formation_error_final_m"]
    assert ev - co < 0.3
    assert paper_runs["strategy2-event", seed]["coordination_error_final"] <= 0.3


def test_coarse_trigger_still_coordinates(paper_runs):
    """eps^2 = 4 m (seed 1): fewer messages, and still xi <= 0.6 and the formation
    within 0.3 m of continuous communication's (per_link gave xi = 2.5)."""
    m = run_paper("strategy2-event", 1, "coordination.epsilon2_m=4.0")[0]
    fine = paper_runs["strategy2-event", 1]
    assert m["coordination_error_final"] <= 0.6
    assert m["formation_error_final_m"] - \
        paper_runs["strategy2-continuous", 1]["formation_error_final_m"] < 0.3
    assert 0 < m["broadcasts_total"] < fine["broadcasts_total"] / 2


@pytest.mark.parametrize("seed", SEEDS)
def test_broadcasts_at_start_and_on_turns_fig5(paper_runs, seed):
    m = paper_runs["strategy2-event", seed]
    assert m["broadcasts_total"] > 0
    assert m["broadcast_rate_turn_hz"] > 3 * m["broadcast_rate_straight_hz"]
    first_minute_rate = m["broadcasts_first_60s"] / 60.0
    assert first_minute_rate > 3 * m["broadcast_rate_straight_hz"]


@pytest.mark.parametrize("seed", SEEDS)
def test_event_sends_at_most_5_percent_of_periodic(paper_runs, seed):
    ev = paper_runs["strategy2-event", seed]["broadcasts_total"]
    per = paper_runs["strategy2-periodic", seed]["broadcasts_total"]
    assert per >= 0.99 * 3 * 10 * 520          # 10 Hz from each of three vehicles
    assert ev <= 0.05 * per


def test_strategy1_targets_never_separate(paper_runs):
    """Equal gamma_i(0) and constant speed: eq. (7) keeps targets together, no message."""
    m = paper_runs["strategy1-event", 1]
    assert m["broadcasts_total"] == 0
    assert m["coordination_error_final"] == 0.0


def test_periodic_at_control_rate_equals_continuous(paper_runs):
    """Resetting eq. (14) every tick is eq. (13): the two runs must agree exactly."""
    a, b = paper_runs["strategy2-periodic", 1], paper_runs["strategy2-continuous", 1]
    for key in ("formation_error_rms_m", "pf_error_final_m", "coordination_error_final"):
        assert a[key] == b[key]

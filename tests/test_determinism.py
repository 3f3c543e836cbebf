"""Same scenario and seed, same numbers; another seed, other noise (docs/design.md section 10)."""
from __future__ import annotations

from conftest import run_paper

SHORT = ("run.duration_s=60.0",)
NOT_REPRODUCIBLE = {"wall_time_s", "realtime_factor"}


def _numbers(metrics):
    return {k: v for k, v in metrics.items() if k not in NOT_REPRODUCIBLE}


def test_same_seed_same_metrics_and_timeseries(tmp_path):
    m1, r1 = run_paper("strategy2-event", 7, *SHORT)
    m2, r2 = run_paper("strategy2-event", 7, *SHORT)
    assert _numbers(m1) == _numbers(m2)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    r1.recorder.write_csv(a)
    r2.recorder.write_csv(b)
    assert a.read_bytes() == b.read_bytes()


def test_other_seed_other_noise():
    _, r1 = run_paper("strategy2-event", 1, *SHORT)
    _, r2 = run_paper("strategy2-event", 2, *SHORT)
    c1, c2 = r1.recorder.columns(), r2.recorder.columns()
    # Initial truth is the same, the sensed signals (and so the estimates) differ.
    assert c1["x_m"][0] == c2["x_m"][0]
    assert (c1["vc_hat_x_mps"] != c2["vc_hat_x_mps"]).mean() > 0.9


def test_a_run_until_the_path_end_ends_at_the_same_tick_every_time(tmp_path):
    """A 40 m line, no fixed duration: the end and every number repeat; another seed's
    noise moves the arrivals (so the end is measured, not fixed)."""
    line = ("run.max_duration_s=90.0", "path.type=line", "path.leg_length_m=40.0")
    (m1, r1), (m2, r2), (m3, r3) = (run_paper("strategy2-event", s, *line) for s in (7, 7, 8))
    assert _numbers(m1) == _numbers(m2)
    assert r1.extra["end"] == r2.extra["end"] and r1.extra["end"]["reason"] == "path_end"
    assert r1.sim_time_s == r1.extra["end"]["t_s"] < 90.0
    assert r3.extra["end"]["arrivals_s"] != r1.extra["end"]["arrivals_s"]
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    r1.recorder.write_csv(a)
    r2.recorder.write_csv(b)
    assert a.read_bytes() == b.read_bytes()

"""tools/acoustic_study.py end to end on its --quick grid (60 s runs, anchor, two slot lengths)."""
import csv
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from comms.modem_profiles import MODEMS  # noqa: E402
from tools.acoustic_study import (DELAY_MEDIA, MEDIA, PROTOCOLS, QUICK_MEDIA, RANGES_M,  # noqa: E402
                                  fer_crossing, main, protocol_overrides)

N = {"paper": 3, "chain5": 5}
TICKS = 600                 # 60 s at 10 Hz


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("acoustic-study")
    png, table = tmp / "a.png", tmp / "a.csv"
    assert main(["--quick", "--jobs", "1", "--out", str(png), "--csv", str(table)]) == 0
    return png, list(csv.DictReader(table.open()))


def _runs(rows):
    return {(r["scenario"], r["medium"], r["scheme"], r["case"]): r for r in rows
            if r["scheme"] != "range"}


def test_quick_grid_has_every_point_and_a_figure(quick):
    png, rows = quick
    runs = _runs(rows)
    want = {(sc, md, s, "") for sc in N for md in QUICK_MEDIA
            for s in ("event", "every_slot", "periodic")}
    want |= {("paper", md, f"delay_{p}", case) for md in QUICK_MEDIA if md in DELAY_MEDIA
             for p in PROTOCOLS for case in (("paper",) if p == "naive" else ("paper", "tdma"))}
    assert set(runs) == want
    assert all(float(r["seeds"]) == 1 and r["estimator"] == "anchor" for r in runs.values())
    rng = [r for r in rows if r["scheme"] == "range"]
    assert sorted({r["modem"] for r in rng}) == sorted(MODEMS)
    assert len(rng) == len(MODEMS) * len(RANGES_M)
    assert png.stat().st_size > 50_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_periodic_at_the_budget_sends_the_event_triggered_frames(quick):
    """Rate 10/k Hz, k whole control ticks: the fleet sends n floor(599 / k) broadcasts,
    so the achievable counts are n floor(599 / k) apart at neighbouring k; under TDMA the
    last cycle's broadcasts may still wait for their slot (up to n frames either way:
    one more at the final tick)."""
    runs = _runs(quick[1])
    for (sc, md, scheme, _), r in runs.items():
        if scheme != "periodic":
            continue
        n, budget = N[sc], float(r["budget_frames"])
        assert budget == float(runs[sc, md, "event", ""]["frames_sent"])
        k = round(10.0 / float(r["periodic_rate_hz"]))
        assert 10.0 / k == pytest.approx(float(r["periodic_rate_hz"]))
        if MEDIA[md][1] == "tdma":      # no shorter than a TDMA cycle
            assert k >= round(10 * n * MEDIA[md][2])
        step = n * ((TICKS - 1) // (k - 1) - (TICKS - 1) // k) if k > 1 else 0
        assert abs(float(r["frames_sent"]) - budget) <= max(step, n) + n, (sc, md, k, r)


def test_every_slot_fills_every_tdma_slot_and_outspends_event_triggering(quick):
    runs = _runs(quick[1])
    for sc in N:
        for md in QUICK_MEDIA:
            slot = runs[sc, md, "every_slot", ""]
            ev = runs[sc, md, "event", ""]
            # one frame per slot: 60 s / slot_s slots whatever the fleet (plus the final tick's)
            assert abs(float(slot["frames_sent"]) - 60 / MEDIA[md][2]) <= 1
            on_air = float(slot["airtime_s"]) / float(slot["frame_airtime_s"])
            assert on_air == pytest.approx(round(on_air), abs=1e-6)   # whole frames
            assert 0 <= float(slot["frames_sent"]) - round(on_air) <= 1   # + the final tick's
            assert float(slot["airtime_s"]) >= float(ev["airtime_s"])
            assert float(slot["energy_j"]) >= float(ev["energy_j"])
            assert float(slot["broadcasts_total"]) > 20 * float(slot["frames_sent"])  # replaced
        one_s = QUICK_MEDIA[0]
        assert float(runs[sc, one_s, "every_slot", ""]["airtime_s"]) > \
            1.15 * float(runs[sc, one_s, "event", ""]["airtime_s"])


def test_frame_error_grows_with_range_and_fails_past_the_one_percent_range(quick):
    rng = [r for r in quick[1] if r["scheme"] == "range"]
    for m in MODEMS:
        pts = sorted(((float(r["range_m"]), float(r["fer"]), float(r["snr_db"])) for r in rng
                      if r["modem"] == m))
        fer = [p[1] for p in pts]
        snr = [p[2] for p in pts]
        assert all(a <= b for a, b in zip(fer, fer[1:])), m
        assert all(a > b for a, b in zip(snr, snr[1:])), m
        assert fer[0] < 1e-6 and fer[-1] > 0.999, m   # 10 m: through; 31.6 km: lost
        r1, r50 = fer_crossing(m, 0.01), fer_crossing(m, 0.5)
        assert pts[0][0] < r1 < r50 < pts[-1][0], m
        for r, f, _ in pts:             # the crossings agree with the sampled curve
            assert f <= 0.011 if r < r1 * 0.999 else True
            assert f >= 0.49 if r > r50 * 1.001 else True


def test_delay_protocol_timings_rescaled_to_the_tdma_cycle():
    assert protocol_overrides("naive") == ["coordination.mode=event",
                                           "coordination.estimator=anchor",
                                           "coordination.delay_protocol=none"]
    paper = protocol_overrides("taumax")
    assert "coordination.tau_max_s=4.5" in paper
    tdma = protocol_overrides("taumax", 12.0, 2.1)        # FSK, 4 s slots, 3 vehicles
    assert "coordination.tau_max_s=28.7" in tdma          # 2 (12 + 2.1 + 0.2) + 0.1
    hs = protocol_overrides("handshake", 12.0, 2.1)
    assert {"coordination.handshake_timeout_s=28.7",
            "coordination.handshake_margin_s=12.0"} <= set(hs)


@pytest.mark.parametrize("argv, named", [
    (["--seeds", "1,x"], "--seeds"), (["--jobs", "0"], "--jobs"), (["--duration", "nan"], "--duration"),
    (["--duration", "-5"], "--duration"), (["--estimators", "anchor,bogus"], "bogus"),
    (["--out", "/nonexistent-dir/x.png"], "does not exist")])
def test_hostile_arguments_exit_2_naming_the_argument_and_run_nothing(argv, named, capsys):
    from tools.acoustic_study import main
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and named in capsys.readouterr().err

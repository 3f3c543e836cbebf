"""tools/epsilon_tradeoff.py end to end on a tiny grid (60 s runs, two estimators)."""
import csv
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tools.epsilon_tradeoff import main, period_ticks  # noqa: E402

EPS2 = (0.5, 2.0)
ESTS = ("anchor", "per_link")


def test_tiny_grid_trades_messages_for_coordination_and_matches_budgets(tmp_path):
    png, table = tmp_path / "eps.png", tmp_path / "eps.csv"
    assert main(["--eps2", ",".join(f"{e:g}" for e in EPS2), "--estimators", ",".join(ESTS),
                 "--duration", "60", "--jobs", "1", "--out", str(png), "--csv", str(table)]) == 0
    rows = list(csv.DictReader(table.open()))
    event = {(r["estimator"], float(r["eps2_m"])): r for r in rows if r["scheme"] == "event"}
    assert set(event) == {(e, x) for e in ESTS for x in EPS2}
    for e in ESTS:          # Sec. 4.2: a larger epsilon^2 sends fewer messages
        msgs = [float(event[(e, x)]["broadcasts_total"]) for x in EPS2]
        assert all(a > b > 0 for a, b in zip(msgs, msgs[1:])), (e, msgs)
    periodic = [r for r in rows if r["scheme"] == "periodic" and r["eps2_m"]]
    assert len(periodic) == len(EPS2)
    for r in periodic:      # time-triggered at the first estimator's event budget
        budget = float(event[(ESTS[0], float(r["eps2_m"]))]["broadcasts_total"])
        assert float(r["budget"]) == budget
        assert abs(float(r["broadcasts_total"]) - budget) <= 0.1 * budget, r
        assert 10.0 / float(r["periodic_rate_hz"]) == round(10.0 / float(r["periodic_rate_hz"]))
    refs = {r["scheme"]: r for r in rows if not r["eps2_m"]}
    assert set(refs) == {"periodic", "continuous"} and refs["periodic"]["periodic_rate_hz"] == "10.0"
    for r in refs.values():  # every tick, far more than any event-triggered point
        assert float(r["broadcasts_total"]) > 5 * max(float(x["broadcasts_total"])
                                                      for x in event.values())
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_period_is_a_whole_number_of_ticks_nearest_the_budget():
    # 3 vehicles, 600 ticks: every k ticks gives 3 floor(599 / k) messages
    assert period_ticks(15, 3, 600) == 100        # 3 x 5
    assert period_ticks(10 ** 6, 3, 600) == 1     # more than every tick: every tick
    k = period_ticks(100, 3, 600)
    assert abs(3 * (599 // k) - 100) <= 3 // 2 + 1


def test_a_bad_scenario_is_refused_before_any_run(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[coordination]\nepsilon2_m = -1\n')
    for scenario in (bad, tmp_path / "missing.toml"):
        with pytest.raises(SystemExit) as exc:
            main(["--scenario", str(scenario), "--out", str(tmp_path / "x.png")])
        assert exc.value.code == 2
    assert "epsilon2_m" in capsys.readouterr().err and not (tmp_path / "x.png").exists()

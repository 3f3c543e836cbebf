"""tools/estimator_table.py: what it runs and how it reports (no simulation here)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tools.estimator_table import ESTIMATORS, specs, tables  # noqa: E402

from runtime.config import load_scenario  # noqa: E402


def test_runs_cover_every_case_and_keep_fleet_off_the_protocols(tmp_path):
    todo = specs(("paper", "delay", "fleets", "gentle"), ESTIMATORS, [1, 2], [1], tmp_path)
    keys = [s[0] for s in todo]
    assert len(keys) == len(set((k, s[2]) for k, s in zip(keys, todo)))     # no repeats
    paper = [k for k in keys if k[0] == "paper"]
    assert len(paper) == 2 * (1 + 2 * len(ESTIMATORS))
    delay = {(k[1], k[2]) for k in keys if k[0] == "delay"}
    assert ("fleet", "naive") in delay and ("fleet", "taumax") not in delay
    assert ("anchor", "handshake") in delay
    assert {k[2] for k in keys if k[0] == "fleets"} == {"5-chain", "5-ring", "8-chain",
                                                         "8-ring"}
    for key, path, seed, sets in todo:       # every run's scenario is valid
        if key[0] in ("fleets", "gentle") and key[1] == "anchor":
            scn = load_scenario(path, [f"run.seed={seed}", *sets]).scenario
            assert scn.coordination.estimator == "anchor"
            if key[0] == "gentle":          # the run covers the whole path
                assert scn.path.turn_radius_m == 3 * 5.0 * (len(scn.vehicles) - 1)
                assert scn.run.duration_s > (450 + 6.28 * scn.path.turn_radius_m) / 1.25


def test_tables_report_mean_and_worst():
    runs = [{"key": ["paper", "continuous", 1.0], "seed": s, "formation_error_final_m": 0.04,
             "broadcasts_total": 15597, "coordination_error_final": 0.04,
             "estimator_desync_max": 0.0} for s in (1, 2)]
    runs += [{"key": ["paper", "anchor", 1.0], "seed": s, "formation_error_final_m": f,
              "broadcasts_total": b, "coordination_error_final": x,
              "estimator_desync_max": 0.0} for s, f, b, x in ((1, 0.05, 70, 0.1),
                                                              (2, 0.07, 80, 0.3))]
    text = tables(runs, ["anchor"])
    assert "| anchor | 1 | 75 | 0.200 (0.300) | 0.060 (0.070) | 0.020 (0.030) |" in text
    assert "| continuous | - | 10 Hz |" in text

"""A hostile measurement is dropped and counted by the autopilot's intake exactly alike in
an in-process run and across processes (autopilot/step.py, sil/runner/inprocess.py): the
scenario's [faults] make the vehicle's sensors send a forged sample just before the
genuine one of a tick; the genuine one is used, so the run's numbers do not change."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from conftest import PAPER
from cpf.cli import main
from runtime.config import load_scenario
from runtime.errors import ConfigError

# (vehicle, tick, kind) -> the plausibility reason that drops it (autopilot/plausibility.py)
FAULTS = [(2, 10, "non_finite"), (2, 11, "envelope"), (1, 12, "jump"), (3, 13, "future"),
          (3, 14, "future"), (3, 14, "non_finite")]
REASON = {"non_finite": "non_finite", "envelope": "envelope", "jump": "jump", "future": "tick"}


def _scenario(tmp_path: Path, faults) -> Path:
    lines = [f'base = "{PAPER / "strategy2-event.toml"}"', "[run]", "duration_s = 4.0"]
    for vehicle, tick, kind in faults:
        lines += ["[[faults.measurements]]", f"vehicle = {vehicle}", f"tick = {tick}",
                  f'kind = "{kind}"']
    path = tmp_path / f"faults-{len(faults)}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _run(scenario: Path, out: Path, mode: str) -> dict:
    assert main(["run", str(scenario), "--mode", mode, "--out", str(out), "--quiet",
                 "--port-base", "auto", "--no-plots"]) == 0
    return json.loads((out / "metrics.json").read_text())


def _measurement_drops(metrics: dict) -> dict:
    return {v: d["autopilot_measurements"] for v, d in metrics["mavlink_drops"].items()
            if "autopilot_measurements" in d}


def test_forged_measurements_are_dropped_and_counted_alike_in_every_mode(tmp_path):
    expected: dict[str, dict[str, int]] = {}
    for vehicle, _, kind in FAULTS:
        per = expected.setdefault(str(vehicle), {})
        per[REASON[kind]] = per.get(REASON[kind], 0) + 1
    hostile = _scenario(tmp_path, FAULTS)
    inproc = _run(hostile, tmp_path / "inproc", "inprocess")
    lock = _run(hostile, tmp_path / "lock", "lockstep")
    assert _measurement_drops(inproc) == expected
    assert _measurement_drops(lock) == expected
    clean = _run(_scenario(tmp_path, []), tmp_path / "clean", "inprocess")
    assert _measurement_drops(clean) == {}
    for name in ("timeseries.csv", "estimates.csv", "router.jsonl"):   # nothing latched
        data = (tmp_path / "inproc" / name).read_bytes()
        assert data == (tmp_path / "lock" / name).read_bytes(), name
        assert data == (tmp_path / "clean" / name).read_bytes(), name


@pytest.mark.parametrize("fault, needle", [
    ({"vehicle": 9, "tick": 3, "kind": "jump"}, "vehicles [9] are not in the scenario"),
    ({"vehicle": 1, "tick": 0, "kind": "jump"}, "'faults.measurements[0].tick' = 0"),
    ({"vehicle": 1, "tick": 3, "kind": "teleport"}, "'faults.measurements[0].kind' = 'teleport'"),
    ({"vehicle": 1, "tick": 3, "kind": "jump", "extra": 1}, "faults.measurements[0].extra"),
])
def test_bad_faults_are_refused_at_load(tmp_path, fault, needle):
    body = ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in fault.items())
    path = tmp_path / "bad.toml"
    path.write_text(f'base = "{PAPER / "strategy2-event.toml"}"\n'
                    f"[faults]\nmeasurements = [{{ {body} }}]\n")
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_scenario(path)

"""run.realtime_priority: SCHED_FIFO for the real-time loops, refused gracefully."""
from __future__ import annotations

import os
import threading

import pytest

from conftest import PAPER
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.process import raise_priority

SCENARIO = PAPER / "strategy2-event.toml"


@pytest.mark.parametrize("value", ["-1", "100", "2.5", "'high'", "true"])
def test_a_priority_outside_0_to_99_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match="run.realtime_priority"):
        load_scenario(SCENARIO, [f"run.realtime_priority={value}"])


def test_zero_leaves_normal_scheduling():
    assert raise_priority(0, "test") == "normal"


def test_a_refused_priority_is_reported_and_the_process_goes_on(monkeypatch, capsys):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    assert raise_priority(10, "plant 3") == "normal (SCHED_FIFO 10 refused)"
    err = capsys.readouterr().err
    assert "plant 3: real-time priority 10 refused" in err and "realtime_priority = 0" in err


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_a_granted_priority_applies_to_the_calling_thread_only():
    result = {}

    def worker():   # a thread of its own, so the test process keeps its scheduling
        result["got"] = raise_priority(5, "test")
        result["policy"] = os.sched_getscheduler(0)
    t = threading.Thread(target=worker)
    t.start()
    t.join(10.0)
    if result["got"].startswith("normal"):
        pytest.skip("this machine refuses SCHED_FIFO")
    assert result == {"got": "SCHED_FIFO 5", "policy": os.SCHED_FIFO}
    assert os.sched_getscheduler(0) == os.SCHED_OTHER

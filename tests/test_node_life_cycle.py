"""The one node life cycle (runtime/node.py): the drivers' order, the watchdog, the
statistics, and that a node stopped or failing at any point still reports and closes."""
from __future__ import annotations

import pytest

from runtime import node as node_mod
from runtime.node import Node
from runtime.node_io import Stalled
from runtime.process import Stopped


class Toy(Node):
    """A node whose peer delivers tick k's input after ``lag`` polls."""
    name = ready_name = "toy"

    def __init__(self, n=5, lag=2, fail_at=None, run_dir=None):
        self.n, self.lag, self.fail_at, self.run_dir = n, lag, fail_at, run_dir
        self.log: list[str] = []
        self.polls = 0
        self.have: set[int] = set()
        self.reported = self.closed = None
        self.stall_s = 0.2

    def connect(self):
        self.log.append("connect")

    def start(self):
        self.log.append("start")

    def begin_lockstep(self):
        self.log.append("begin")

    def running(self, k):
        return k < self.n

    def inputs(self, k):
        self.polls += 1
        if self.polls % (self.lag + 1) == 0:
            self.have.add(k)
            return True
        return False

    def due(self, k):
        return k in self.have

    def step(self, k):
        if k == self.fail_at:
            raise Stopped("SIGTERM")
        assert k in self.have, "a tick ran before its inputs"
        self.log.append(f"step {k}")

    def finish(self):
        self.log.append("finish")

    def report(self, loop, ended):
        self.reported, self.ended = loop, ended

    def close(self):
        self.closed = True


def test_lockstep_driver_runs_every_tick_once_in_order_after_its_inputs(tmp_path):
    toy = Toy(run_dir=tmp_path)
    assert toy.run("lockstep") == 0
    assert toy.log == ["connect", "start", "begin"] + [f"step {k}" for k in range(5)] + ["finish"]
    assert toy.polls == 15                      # lag 2: three polls a tick
    assert toy.reported["ticks"] == 5 and toy.reported["loop_cpu_s"] >= 0.0
    assert toy.ended == "completed"
    assert (tmp_path / "ready" / "toy").exists() and toy.closed


def test_a_stop_in_the_loop_still_reports_and_closes(tmp_path):
    toy = Toy(fail_at=3, run_dir=tmp_path)
    with pytest.raises(Stopped):
        toy.run("lockstep")
    assert toy.log[-1] == "step 2" and toy.reported is None and toy.closed
    assert toy.ended == "stopped: SIGTERM"


def test_the_watchdog_stalls_on_a_silent_peer_and_names_what_it_waited_for():
    toy = Toy(lag=10**9)                        # the peer never answers
    toy.awaiting = lambda k: f"input {k} from the peer"
    with pytest.raises(Stalled, match=r"toy: no input 0 from the peer in 0 s"):
        toy.run("lockstep")
    assert toy.closed and toy.reported is None
    assert toy.ended == "failed: toy: no input 0 from the peer in 0 s"


def test_a_report_that_fails_does_not_hide_why_the_node_ended(tmp_path, capsys):
    toy = Toy(fail_at=1, run_dir=tmp_path)

    def broken(loop, ended):
        raise OSError("disk full")
    toy.report = broken
    with pytest.raises(Stopped):
        toy.run("lockstep")
    assert "could not write its report (disk full)" in capsys.readouterr().err


def test_the_watchdog_forgives_a_slow_peer_that_keeps_answering():
    toy = Toy()
    calls = []

    def poll():
        calls.append(1)
        return True                             # a sign of life every poll
    toy.wait("x", lambda: len(calls) >= 50, poll, stall_s=0.0)
    assert len(calls) == 50


class Ticker(Toy):
    """Real time: ticks at the given wall instants (a fake clock)."""

    def __init__(self, instants, period):
        super().__init__()
        self.instants, self.period_s, self.i = instants, period, -1

    def next_tick(self):
        self.i += 1
        return self.i if self.i < len(self.instants) else None

    def step(self, k):
        self.log.append(f"step {k}")


def test_realtime_driver_measures_jitter_without_the_start_up_interval(monkeypatch):
    # tick 0 waits 5 s for the peer (start-up), then 0.1 s periods with one 0.35 s gap
    instants = iter([0.0, 5.0, 5.1, 5.2, 5.55, 5.65, 5.75, 99.0])
    monkeypatch.setattr(node_mod.time, "monotonic", lambda: next(instants))
    toy = Ticker([0] * 7, period=0.1)
    loop = toy.run_realtime()
    assert loop["ticks"] == 7
    # intervals after the first two ticks: 0.1, 0.1, 0.35, 0.1, 0.1
    assert loop["deadline_misses"] == 1
    assert loop["loop_jitter_max_ms"] == pytest.approx(250.0)
    assert loop["wall_s"] == pytest.approx(99.0)
    assert toy.log[-1] == "finish"


def test_an_unknown_mode_is_refused_before_anything_runs():
    toy = Toy()
    with pytest.raises(ValueError, match="mode"):
        toy.run("warp")
    assert toy.log == []

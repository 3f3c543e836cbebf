"""Forked node processes (sil/runner/spawn.py): exit codes, signals, logs, titles, the fallback."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import PAPER
from runtime.ports import free_port_base
from sil.runner import spawn

SCENARIO = PAPER / "strategy2-event.toml"


def _node(*args: str) -> list[str]:
    return [sys.executable, "-m", "cpf.cli", *args]


def _wait_for(pred, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_a_forked_node_reports_its_exit_status_and_writes_its_log(tmp_path):
    log = tmp_path / "plant.log"
    child = spawn.fork_node(_node("plant", "--scenario", str(tmp_path / "missing.toml"),
                                  "--vehicle", "1"), log)
    assert child.wait(20.0) == 2                # cpf's "bad input" status, as when exec'd
    assert "scenario file not found" in log.read_text()
    assert child.poll() == 2 and child.returncode == 2


def test_a_forked_node_stops_on_sigterm_and_shows_its_command_line(tmp_path):
    log = tmp_path / "plant.log"
    child = spawn.fork_node(_node("plant", "--scenario", str(SCENARIO), "--vehicle", "2",
                                  "--mode", "lockstep", "--run-dir", str(tmp_path / "run"),
                                  "--set", f"endpoints.base_port={free_port_base([1, 2, 3])}"), log)
    try:
        _wait_for(lambda: b"cpf plant" in open(f"/proc/{child.pid}/cmdline", "rb").read()
                  or child.poll() is not None)
        assert child.poll() is None, log.read_text()
        title = open(f"/proc/{child.pid}/cmdline", "rb").read().replace(b"\0", b" ")
        assert b"--vehicle 2" in title
        child.send_signal(signal.SIGTERM)
        code = child.wait(20.0)
    finally:
        child.kill()
    assert code in (143, -signal.SIGTERM), log.read_text()
    with pytest.raises(ChildProcessError):   # reaped: nothing is left behind
        os.waitpid(child.pid, os.WNOHANG)


def test_wait_times_out_like_popen(tmp_path):
    child = spawn.fork_node(_node("plant", "--scenario", str(SCENARIO), "--vehicle", "1",
                                  "--mode", "lockstep", "--run-dir", str(tmp_path / "run"),
                                  "--set", f"endpoints.base_port={free_port_base([1, 2, 3])}"),
                            tmp_path / "p.log")
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(0.2)
    finally:
        child.kill()
        assert child.wait(20.0) == -signal.SIGKILL


def test_no_fork_while_another_thread_runs(monkeypatch):
    monkeypatch.delenv("CPF_SPAWN", raising=False)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert not spawn.can_fork()   # a lock held by that thread would stay held in a child
    finally:
        stop.set()
        t.join(5.0)
    # that thread gone, only native ones decide (an earlier test of this process may have
    # opened a Zenoh session, whose runtime threads stay: then no fork either)
    assert spawn.can_fork() == (not spawn.foreign_threads())
    monkeypatch.setenv("CPF_SPAWN", "exec")
    assert not spawn.can_fork()


def test_no_fork_after_a_zenoh_session_was_opened():
    """A child forked over Zenoh's runtime threads hangs in its own zenoh.open, so a
    process that opened a session (as tests do) execs its children instead."""
    code = ("import zenoh\n"
            "from sil.runner import spawn\n"
            "assert spawn.can_fork(), spawn.foreign_threads()\n"
            "zenoh.open(zenoh.Config()).close()\n"
            "assert not spawn.can_fork() and spawn.foreign_threads()\n")
    env = {k: v for k, v in os.environ.items() if k != "CPF_SPAWN"}
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                  env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr

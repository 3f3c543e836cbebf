"""tools/under_load.py: a command beside a busy process on every core, the busy ones gone
after it, its exit status passed on, a time limit that stops it."""
from __future__ import annotations

import subprocess
import sys
import time

from conftest import ROOT

TOOL = [sys.executable, str(ROOT / "tools" / "under_load.py")]
PROBE = ("import os, time; t = time.process_time(); w = time.monotonic()\n"
         "while time.monotonic() - w < 1.0: pass\n"
         "print(os.getloadavg()[0] >= 0, time.process_time() - t)")


def _spinners() -> int:
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    return sum("multiprocessing.spawn" in line and "under_load" not in line
               for line in out.splitlines())


def _spinners_reach(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred(_spinners()) and time.monotonic() < deadline:
        time.sleep(0.1)
    return pred(_spinners())


def test_the_command_competes_with_busy_processes_and_they_are_gone_after():
    before = _spinners()
    # a command that spins 1 s of wall time gets well under 1 s of CPU beside 4 spinners
    # on this machine's cores (2 here), and its exit status (3) is the tool's
    done = subprocess.run([*TOOL, "--busy", "4", "--", sys.executable, "-c",
                           PROBE + "\nraise SystemExit(3)"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 3, done.stderr
    cpu = float(done.stdout.split()[-1])
    assert cpu < 0.9, f"the command had {cpu:.2f} s of CPU in 1 s: nothing competed"
    deadline = time.monotonic() + 10.0
    while _spinners() > before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _spinners() <= before


def test_a_command_past_its_time_limit_is_stopped_with_124():
    t0 = time.monotonic()
    done = subprocess.run([*TOOL, "--busy", "0", "--timeout", "1", "--", sys.executable, "-c",
                           "import time; time.sleep(60)"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 124 and "ran past 1 s" in done.stderr
    assert time.monotonic() - t0 < 20


def test_no_command_or_hostile_counts_are_refused():
    for argv in ([], ["--busy", "-1", "--", "true"], ["--busy", "100000", "--", "true"],
                 ["--timeout", "nan", "--", "true"], ["--timeout", "0", "--", "true"]):
        done = subprocess.run([*TOOL, *argv], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and "error" in done.stderr, (argv, done.stderr)


def test_a_stopped_tool_stops_its_command_and_its_busy_processes():
    """SIGTERM to the tool (a CI job cancelled, say): the command and every busy process
    end with it, exit 143; none is left spinning."""
    before = _spinners()
    tool = subprocess.Popen([*TOOL, "--busy", "2", "--", sys.executable, "-c",
                             "import time; time.sleep(60)"], stderr=subprocess.PIPE)
    try:
        assert _spinners_reach(lambda n: n >= before + 2, 20.0)
        tool.terminate()
        assert tool.wait(timeout=30) == 143
    finally:
        if tool.poll() is None:
            tool.kill()
    assert _spinners_reach(lambda n: n <= before, 10.0)
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert "time.sleep(60)" not in out   # the command is gone too


def test_busy_processes_end_with_a_tool_that_is_killed():
    before = _spinners()
    tool = subprocess.Popen([*TOOL, "--busy", "2", "--", sys.executable, "-c",
                             "import time; time.sleep(3)"])
    try:
        assert _spinners_reach(lambda n: n >= before + 2, 20.0)
        tool.kill()   # no clean-up of its own: the kernel's parent-death signal ends them
        tool.wait(timeout=30)
    finally:
        if tool.poll() is None:
            tool.kill()
    assert _spinners_reach(lambda n: n <= before, 10.0)

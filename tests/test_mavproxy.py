"""With a real ground station: MAVProxy against a real-time run.

MAVProxy (the test extra) is driven through its stdin as a person types (reduced
module list: no terrain download, no network; its FTP module on, as by default);
every wait is bounded. Every vehicle is detected with its mode and arm state; the
parameters come at once (the FTP refusal makes MAVProxy fall back to
PARAM_REQUEST_LIST, no "FTP: request timed out"), for each vehicle selected; ``param
show`` lists, ``param set`` sticks and is recorded; ``mode HOLD`` stops a vehicle and
``mode GUIDED`` resumes it; ``wp list`` returns its lane; arm/disarm acknowledged.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import PAPER, ROOT
from runtime.ports import free_port_base

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
pytestmark = pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                                reason="MAVProxy is in the test extra: pip install -e '.[test]'")


class Lines:
    """A process's output lines, read on a thread; ``expect`` waits (bounded) for a regex."""

    def __init__(self, proc):
        self.proc, self.lines, self.pos = proc, [], 0
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float, from_start: bool = False):
        rx, i = re.compile(pattern), 0 if from_start else self.pos
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while i < len(self.lines):
                m = rx.search(self.lines[i])
                i += 1
                if m:
                    self.pos = max(self.pos, i)
                    return m
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy: no {pattern!r} in {timeout_s} s; last lines:\n"
                             + "\n".join(self.lines[-30:]))


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavproxy_watches_commands_and_tunes_the_fleet(tmp_path):
    port = _free_udp_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(tmp_path))   # no ~/.mavproxy of the user
    mp = subprocess.Popen([sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}",
                           f"--state-basedir={tmp_path}", "--target-system=1",
                           "--default-modules=param,wp,mode,arm,misc,cmdlong,ftp"], env=env, cwd=tmp_path, text=True, bufsize=1,
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = tmp_path / "run"
    run = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "run", str(PAPER / "strategy2-event.toml"),
         "--mode", "realtime", "--duration", "45", "--out", str(out), "--quiet", "--no-plots",
         "--port-base", str(free_port_base([1, 2, 3])),
         "--set", f"endpoints.gcs=udp:127.0.0.1:{port}", "--set", "mavlink.vehicle_type=surface_boat"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    gcs = Lines(mp)
    try:
        for vid in (1, 2, 3):
            gcs.expect(rf"Detected vehicle {vid}:1 on link 0", 60, from_start=True)
        gcs.expect(r"GUIDED>", 30, from_start=True)               # the mode, by its Rover name
        gcs.expect(r"Received \d+ parameters", 10, from_start=True)   # FTP refused: at once
        gcs.send("vehicle 2")                                      # each vehicle's, selected
        gcs.expect(r"Received \d+ parameters", 10)
        gcs.send("param show SYSID_THISMAV")
        gcs.expect(r"SYSID_THISMAV\s+2\.0", 10)                   # C-cast: the number itself
        gcs.send("vehicle 1")
        gcs.expect(r"Set vehicle 1", 10)
        gcs.send("param show INL_K_U")
        gcs.expect(r"INL_K_U\s+1500\.0", 10)
        gcs.send("param set INL_K_U 1650")
        time.sleep(1.0)
        gcs.send("param show INL_K_U")
        gcs.expect(r"INL_K_U\s+1650\.0", 10)
        gcs.send("wp list")
        n = int(gcs.expect(r"Requesting (\d+) waypoints", 15).group(1))
        assert n > 10
        gcs.expect(rf"Saved {n} waypoints", 20)
        time.sleep(2.0)                              # MAVProxy lists the items after saving them
        gcs.send("mode HOLD")
        gcs.expect(r"DO_SET_MODE: ACCEPTED", 10)
        gcs.expect(r"Mode HOLD|HOLD>", 15)        # the heartbeat's new mode, by its Rover name
        time.sleep(6.0)
        gcs.send("mode GUIDED")
        gcs.expect(r"DO_SET_MODE: ACCEPTED", 10)
        gcs.expect(r"Mode GUIDED|GUIDED>", 15)
        gcs.send("disarm")
        gcs.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 10)
        gcs.expect(r"(^|> )DISARMED", 10)
        gcs.send("arm throttle")
        gcs.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 10)
        gcs.expect(r"(^|> )ARMED", 10)
        _, err = run.communicate(timeout=120)
        assert run.returncode == 0, err
    finally:
        for p in (run, mp):
            if p.poll() is None:
                p.kill()
        mp.communicate(timeout=30)
    assert not [line for line in gcs.lines if "FTP: request timed out" in line]
    metrics = json.loads((out / "metrics.json").read_text())
    assert [(c["vehicle"], c["name"], c["new"]) for c in metrics["param_changes"]] == \
        [(1, "INL_K_U", 1650.0)]
    assert (tmp_path / "run" / "mavlink" / "fc-1.tlog").stat().st_size > 0

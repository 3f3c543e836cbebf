"""A stop signal at any instant of a node's or ``cpf run``'s start-up (interpreter, imports,
the scenario's loading, set-up, the wait for peers) ends it within the stop grace with
128 + the signal (130 SIGINT, 143 SIGTERM), never with a traceback. The instants are a seeded sweep of delays."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import PAPER, ROOT

SCENARIO = PAPER / "strategy2-event.toml"
# from 0.15 s: before that the interpreter itself starts (its own SIGINT handling runs
# before any line of the project's can; cpf/cli.py quiets it from its first line on)
DELAYS = sorted(np.random.default_rng(19).uniform(0.15, 1.6, size=5).round(3))
GRACE_S = 5.0 + 3.0   # runtime/process.py STOP_GRACE_S, and a loaded machine's slack


def _command(role: str, run_dir) -> list[str]:
    cli = [sys.executable, "-m", "cpf.cli"]
    if role == "run":
        return cli + ["run", str(SCENARIO), "--mode", "lockstep", "--duration", "3000",
                      "--out", str(run_dir), "--quiet", "--no-plots", "--port-base", "auto"]
    vehicle = [] if role == "router" else ["--vehicle", "1"]
    return cli + [role, "--scenario", str(SCENARIO), *vehicle, "--run-dir", str(run_dir),
                  "--set", "zenoh.auth=off"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.parametrize("role", ["plant", "autopilot", "router", "run"])
def test_a_stop_at_any_instant_of_the_start_up_ends_quietly(tmp_path, role, signum):
    expected = 128 + signum
    for n, delay in enumerate(DELAYS):
        proc = subprocess.Popen(_command(role, tmp_path / f"r{n}"), cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        time.sleep(delay)
        t0 = time.monotonic()
        proc.send_signal(signum)
        try:
            _, err = proc.communicate(timeout=GRACE_S + 30)
        finally:
            if proc.poll() is None:
                proc.kill()
        took = time.monotonic() - t0
        text = err.decode(errors="replace")
        if signum == signal.SIGINT and _in_interpreter_start_up(text):
            # on a loaded machine the interpreter's own start-up (site, before any line of
            # the project can run) may outlast the delay: CPython's own report, nothing run
            assert not (tmp_path / f"r{n}").exists(), text
            continue
        assert "Traceback" not in text, f"{role} stopped {delay} s in:\n{text}"
        # killed by the signal itself before Python ran our code: what a shell reports as
        # 128 + signum, with nothing printed
        assert proc.returncode in (expected, -signum), (delay, proc.returncode, text)
        assert took < GRACE_S, f"{role} took {took:.1f} s to stop ({delay} s in)"


def _in_interpreter_start_up(text: str) -> bool:
    """CPython's report of a KeyboardInterrupt while it imported ``site`` (its start-up,
    before ``-m cpf.cli`` runs): the traceback holds no module of the project."""
    project = ("/cpf/", "/runtime/", "/sil/", "/comms/", "/autopilot/")
    return "Fatal Python error: init_import_site" in text and \
        not any(p in text for p in project)


# A stop while the command line is parsed (seen once under load: a KeyboardInterrupt out of
# argparse's regular expressions): the signal is sent from inside parse_args itself, so
# the instant is hit every time, not by chance.
_STOP_IN_PARSE = """
import argparse, os, signal, sys
import cpf.cli
parse = argparse.ArgumentParser.parse_args
def parse_after_a_stop(self, *args, **kwargs):
    if self.prog == "cpf":   # the top parser, not a subcommand's
        os.kill(os.getpid(), signal.{name})
    return parse(self, *args, **kwargs)
argparse.ArgumentParser.parse_args = parse_after_a_stop
sys.argv = ["cpf", "autopilot", "--scenario", sys.argv[1], "--vehicle", "1",
            "--run-dir", sys.argv[2]]
sys.exit(cpf.cli.console())
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_while_the_command_line_is_parsed_ends_quietly(tmp_path, signum):
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", _STOP_IN_PARSE.format(name=signum.name),
                           str(SCENARIO), str(run_dir)], cwd=ROOT, capture_output=True,
                          timeout=60)
    text = proc.stderr.decode(errors="replace")
    assert "Traceback" not in text, text
    assert proc.returncode == 128 + signum, (proc.returncode, text)
    assert not run_dir.exists()

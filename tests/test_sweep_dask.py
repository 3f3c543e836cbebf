"""``cpf sweep --scheduler``: the same sweep on a real Dask cluster (a scheduler and two
workers started as separate processes with Dask's own commands) gives the local pool's
numbers; an unreachable scheduler is a clear error."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from conftest import PAPER, ROOT
from cpf.cli import main

pytest.importorskip("distributed")

SCENARIO = PAPER / "strategy2-event.toml"
NOT_REPRODUCIBLE = {"wall_time_s", "realtime_factor"}
ARGS = ["--seeds", "1-2", "--grid", "coordination.epsilon2_m=0.5,1.0", "--duration", "30",
        "--quiet"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args, log):
    """``dask ARGS`` (Dask's own command line) in its own process group, cwd = the repo so
    the workers import this checkout."""
    return subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=ROOT, stdout=log,
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)     # the nanny's worker too, if still there
        except (ProcessLookupError, PermissionError):
            pass
        p.wait(timeout=10)


def _workers(address: str) -> int:
    from distributed import Client
    with Client(address, timeout="5s", set_as_default=False) as client:
        return len(client.scheduler_info()["workers"])


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    logs = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        with (logs / "scheduler.log").open("wb") as log:
            procs.append(_dask("scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard", log=log))
        for k in (1, 2):
            with (logs / f"worker-{k}.log").open("wb") as log:
                procs.append(_dask("worker", address, "--nworkers", "1", "--nthreads", "1",
                                   "--no-dashboard", log=log))
        deadline, n = time.monotonic() + 90, 0
        while time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs), (logs / "scheduler.log").read_text()
            try:
                n = _workers(address)
            except OSError:
                n = 0
            if n == 2:
                break
            time.sleep(0.5)
        assert n == 2, "the cluster did not come up within 90 s"
        yield address
    finally:
        _stop(procs)


def _metrics(out):
    return {p.parent.name: {k: v for k, v in json.loads(p.read_text()).items()
                            if k not in NOT_REPRODUCIBLE}
            for p in sorted(out.glob("runs/*/metrics.json"))}


def test_dask_sweep_equals_the_local_sweep(cluster, tmp_path):
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert main(["sweep", str(SCENARIO), *ARGS, "--jobs", "2", "--out", str(local)]) == 0
    assert main(["sweep", str(SCENARIO), *ARGS, "--scheduler", cluster, "--out", str(remote)]) == 0
    a, b = _metrics(local), _metrics(remote)
    assert len(a) == 4 and a == b
    for run in a:        # the run directories came back whole, with the same time series
        assert (local / "runs" / run / "timeseries.csv").read_bytes() == \
            (remote / "runs" / run / "timeseries.csv").read_bytes()
        assert (local / "runs" / run / "scenario.resolved.toml").read_bytes() == \
            (remote / "runs" / run / "scenario.resolved.toml").read_bytes()
        record = json.loads((remote / "runs" / run / "run.json").read_text())
        assert record["where"] == f"dask {cluster}" and record["exit_code"] == 0
    strip = lambda text: [",".join(line.split(",")[:-1]) for line in text.splitlines()]  # noqa: E731
    assert strip((local / "summary.csv").read_text()) == strip((remote / "summary.csv").read_text())
    # resumed on the cluster: nothing to do, the same summary
    assert main(["sweep", str(SCENARIO), *ARGS, "--scheduler", cluster, "--out", str(remote)]) == 0
    assert _metrics(remote) == b


def test_unreachable_scheduler_is_a_clear_error_and_runs_nothing(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"         # nobody listens there
    start = time.monotonic()
    code = main(["sweep", str(SCENARIO), "--seeds", "1", "--duration", "20", "--quiet",
                 "--scheduler", address, "--connect-timeout", "2", "--out", str(tmp_path / "o")])
    assert code == 1 and time.monotonic() - start < 30
    assert f"--scheduler {address}: cannot reach a Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("address", ["garbage::addr", "http://host:1", "tcp://host"])
def test_malformed_scheduler_address_exits_2(tmp_path, capsys, address):
    assert main(["sweep", str(SCENARIO), "--seeds", "1", "--quiet", "--scheduler", address,
                 "--out", str(tmp_path / "o")]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _worker_runs() -> list[int]:
    """pids of cpf run processes that Dask tasks started (in their cpf-sweep-* temp dirs)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ")
                with open(f"/proc/{d}/stat") as f:
                    state = f.read().split()[2]
            except OSError:
                continue
            if b"cpf.cli run" in cmd and b"/cpf-sweep-" in cmd and state != "Z":
                pids.append(int(d))
    return pids


def test_ctrl_c_stops_the_runs_on_the_workers(cluster, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cpf.cli", "sweep", str(SCENARIO), "--seeds", "1-6",
         "--duration", "2000", "--scheduler", cluster, "--out", str(out), "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while len(_worker_runs()) < 2 and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        assert len(_worker_runs()) == 2, "the workers did not start their runs within 60 s"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 130, err
    deadline = time.monotonic() + 20          # each task sees the stop event within a second
    while _worker_runs() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _worker_runs() == []
    assert (out / "summary.csv").exists()

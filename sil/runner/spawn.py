"""Start the run's node processes by forking a harness that has their code loaded.

A node started as ``python -m cpf.cli plant ...`` spends ~0.35 s of CPU on the
interpreter's start and its imports (pydantic, numpy, pymavlink's dialect, zenoh)
before it does anything; a 32-vehicle run starts 65 of them on 2 cores, which was
most of its start-up (measured with ``tools/bench.py --fleet 32``). ``preload()``
imports the node modules once in the harness; ``fork_node(argv, log)`` then forks a
child that runs the same command line in-process (``sil.runner.nodes.main``), as
multiprocessing's "fork" start method does. The child is the harness's own child,
so waiting, signals and PR_SET_PDEATHSIG work as with ``subprocess.Popen``; its
process title is set to the command line (``ps`` shows ``cpf plant --vehicle 2 ...``).

Forking is safe only while the harness has one Python thread (a thread holding a
lock at the fork would leave that lock held forever in the child), so the harness
falls back to ``subprocess.Popen`` otherwise, e.g. inside a test process that runs a
Dask client. Field deployments start each node on its own and are not concerned.
"""
from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

NODE_MODULES = ("sil.vehicle.process", "autopilot.process", "comms.router_process",
                "sil.runner.nodes")


def preload() -> None:
    """Import what the nodes run (once, in the harness, before forking), then freeze
    the harness's objects out of the garbage collector's reach: a collection in a
    child would otherwise write to every inherited object and copy its page."""
    import gc
    import importlib
    for name in NODE_MODULES:
        importlib.import_module(name)
    gc.freeze()


def can_fork() -> bool:
    """Fork unless other threads run here, or ``CPF_SPAWN=exec`` asks for exec (to
    compare, or to debug a node as its own interpreter).

    Other threads: Python's, and native ones with a name of their own. A Zenoh session
    once opened leaves its runtime's threads (``app-0``, ``net-0``, ``acc-0``, ...), and
    a forked child's own ``zenoh.open`` then hangs (tested). OpenBLAS's pool threads
    keep the process's name and are safe to fork over (it re-creates them)."""
    if os.environ.get("CPF_SPAWN", "fork") == "exec":
        return False
    if not hasattr(os, "fork") or threading.active_count() != 1:
        return False
    return not foreign_threads()


def foreign_threads() -> list[str]:
    """Names of this process's native threads not named like its main thread."""
    try:
        main = Path("/proc/self/comm").read_text().strip()
        names = [(t / "comm").read_text().strip() for t in Path("/proc/self/task").iterdir()]
    except OSError:   # no procfs: the Python threads are all we can see
        return []
    return [n for n in names if n != main]


class ForkedNode:
    """The ``subprocess.Popen`` calls the harness uses, for a forked child."""

    def __init__(self, pid: int, argv: list[str]):
        self.pid, self.args = pid, argv
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:   # reaped elsewhere: it is gone, cause unknown
                self.returncode = -signal.SIGKILL
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.005)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def fork_node(argv: list[str], log_path) -> ForkedNode:
    """Fork a child running ``argv`` (``[python, -m, cpf.cli, ROLE, ...]``) with
    stdin from /dev/null and stdout + stderr to ``log_path`` (unbuffered)."""
    sys.stdout.flush()
    sys.stderr.flush()
    log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    pid = os.fork()
    if pid == 0:   # the child: never returns
        code = 1
        try:
            code = _child(argv, log_fd)
        except SystemExit as exc:   # argparse and friends
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:   # noqa: BLE001 - the child must reach os._exit
            traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    os.close(log_fd)
    return ForkedNode(pid, argv)


def _child(argv: list[str], log_fd: int) -> int:
    # the harness's handlers and mask are not the node's (it installs its own)
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    # unbuffered, as the harness's PYTHONUNBUFFERED=1 makes an exec'd node
    sys.stdin = open(0, closefd=False)   # noqa: SIM115
    sys.stdout = io.TextIOWrapper(open(1, "wb", buffering=0, closefd=False), write_through=True)
    sys.stderr = io.TextIOWrapper(open(2, "wb", buffering=0, closefd=False), write_through=True)
    cli_args = argv[3:]   # after python -m cpf.cli
    sys.argv = ["cpf", *cli_args]
    _set_title("cpf " + " ".join(cli_args))
    from sil.runner.nodes import main   # the node sub-commands, without the command line
    return main(cli_args)


def _set_title(title: str) -> None:
    try:
        from setproctitle import setproctitle
    except ImportError:   # ps then shows the harness's command line
        return
    setproctitle(title)

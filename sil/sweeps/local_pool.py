"""Running a sweep's runs on this machine: a pool of threads, each launching one
``cpf run`` subprocess at a time (``--jobs`` of them at once).

Each child gets its own session (process group), so a Ctrl-C at the terminal reaches
only the sweep, which then stops every child the way ``cpf run`` is meant to be
stopped (SIGTERM: it stops its processes and writes what it recorded), waits up to
``GRACE_S`` and kills the group of any child still there. Nothing is left running.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, NamedTuple

from sil.sweeps.plan import RunSpec, write_record

GRACE_S = 20.0      # a stopped cpf run writes its run directory well within this
NOT_STARTED = "not started (sweep interrupted)"


class Outcome(NamedTuple):
    """How one run's process ended: exit code (None: it never ran or was lost) and why."""

    run_id: str
    exit_code: int | None
    error: str | None = None


def cpf_command(args: list[str]) -> list[str]:
    """``cpf ARGS`` as a subprocess of this interpreter (the cwd's code is the one run);
    a ``cpf run`` is ``--supervised``: it ends, as on Ctrl-C, if this process dies."""
    extra = ["--supervised"] if args[:1] == ["run"] else []
    return [sys.executable, "-m", "cpf.cli", *args, *extra]


@contextmanager
def signals_held():
    """Ctrl-C and SIGTERM ignored while the children are being stopped (bounded by
    GRACE_S), so a second Ctrl-C cannot leave one running."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _kill_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_process(proc: subprocess.Popen, grace_s: float = GRACE_S) -> None:
    """SIGTERM (``cpf run`` treats it as Ctrl-C), then SIGKILL of its group after grace_s."""
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        _kill_group(proc, signal.SIGKILL)   # the child and whatever it started
        proc.wait(timeout=grace_s)


class LocalPool:
    """``jobs`` runs at a time as subprocesses; ``run(todo, on_done)`` returns when all
    have ended, or stops them all and re-raises KeyboardInterrupt."""

    def __init__(self, out: Path, jobs: int, plots: bool, run_timeout_s: float | None):
        self.out, self.jobs, self.plots, self.timeout = out, jobs, plots, run_timeout_s
        self._lock = threading.Lock()
        self._procs: dict[str, subprocess.Popen] = {}
        self._stop = threading.Event()

    def prepare(self, todo: list[RunSpec]) -> None:
        pass

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def one(self, spec: RunSpec) -> Outcome:
        try:
            return self._one(spec)
        except Exception as exc:          # an OSError launching or logging: that run fails
            return Outcome(spec.run_id, None, f"{type(exc).__name__}: {exc}")

    def _one(self, spec: RunSpec) -> Outcome:
        run_dir = self.out / "runs" / spec.run_id
        args = spec.run_args(run_dir, self.plots)
        if run_dir.exists():
            args.append("--overwrite")    # only a directory cpf run made (.cpf-run) is replaced
        with (self.out / "logs" / f"{spec.run_id}.log").open("wb") as log:
            with self._lock:
                if self._stop.is_set():
                    return Outcome(spec.run_id, None, NOT_STARTED)
                proc = subprocess.Popen(cpf_command(args), stdout=log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True)
                self._procs[spec.run_id] = proc
            error = None
            try:
                code = proc.wait(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                stop_process(proc)
                code, error = proc.returncode, f"timed out after {self.timeout:g} s"
            finally:
                with self._lock:
                    self._procs.pop(spec.run_id, None)
        write_record(run_dir, spec, code, "local")
        return Outcome(spec.run_id, code, error)

    def run(self, todo: list[RunSpec], on_done: Callable[[RunSpec, Outcome], None]) -> None:
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        pool = ThreadPoolExecutor(max_workers=self.jobs, thread_name_prefix="cpf-sweep")
        futures = {pool.submit(self.one, spec): spec for spec in todo}
        reported = set()

        def report(fut):
            outcome = fut.result()
            reported.add(fut)
            if outcome.error != NOT_STARTED:
                on_done(futures[fut], outcome)

        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in done:
                    report(fut)
        except BaseException:
            with signals_held():
                self._stop_all(pool, [f for f in futures if not f.done()])
                for fut in futures:      # runs that ended while stopping are recorded too
                    if fut not in reported and fut.done() and not fut.cancelled():
                        report(fut)
            raise
        pool.shutdown(wait=True)

    def _stop_all(self, pool: ThreadPoolExecutor, pending) -> None:
        self._stop.set()
        pool.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            procs = list(self._procs.values())
        for proc in procs:
            try:
                proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
        wait([f for f in pending if not f.cancelled()], timeout=GRACE_S)
        for proc in procs:
            if proc.poll() is None:
                _kill_group(proc, signal.SIGKILL)
        wait([f for f in pending if not f.cancelled()], timeout=GRACE_S)

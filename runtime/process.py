"""Life cycle of a node process: die with the harness, stop cleanly on SIGTERM/SIGINT,
tell the harness when it is ready. No orphans: a supervised child asks the kernel to
SIGTERM it when its parent dies (Linux prctl PR_SET_PDEATHSIG), and every process
loop also gives up after a bounded time without progress.
"""
from __future__ import annotations

import ctypes
import gc
import os
import signal
import sys
import threading
from pathlib import Path

PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """Raised in the main thread when the process is asked to stop (SIGTERM, SIGINT).
    ``exit_code``: 128 + the signal's number, as a shell reports it (130 SIGINT, 143
    SIGTERM, also when the parent died)."""

    def __init__(self, name: str, signum: int = signal.SIGTERM):
        super().__init__(name)
        self.exit_code = 128 + int(signum)


STOP_GRACE_S = 5.0   # after a stop request the process is gone within this, whatever hangs


# the stop request this process is handling (signum), and whether its exception is
# being handled (a later request is then ignored, unless that exception was swallowed)
STOPS: dict = {"signum": None, "handled": False}
REDELIVER_S = 0.02   # a swallowed stop is asked again this soon


def stop_requested(signum: int) -> bool:
    """Record a stop request; False while an earlier one is being handled (ignore it)."""
    if STOPS["handled"]:
        return False
    STOPS["signum"], STOPS["handled"] = signum, True
    return True


def _unraisable(args) -> None:
    """A stop raised by a signal handler while Python ran a callback or a finalizer (an
    import lock's, logging's) cannot propagate: Python would print it and drop it, and
    the stop would be lost. Ask again a moment later instead, so that it lands in
    ordinary code; anything else goes to Python's own hook."""
    if isinstance(args.exc_value, (Stopped, KeyboardInterrupt)) and STOPS["signum"] is not None:
        STOPS["handled"] = False
        timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), STOPS["signum"]))
        timer.daemon = True
        timer.start()
        return
    sys.__unraisablehook__(args)


def redeliver_swallowed_stops() -> None:
    sys.unraisablehook = _unraisable


def _raise_stopped(signum, frame):
    # the cleanup this starts (rows to disk, sockets and Zenoh sessions closed) gets
    # STOP_GRACE_S; a close that hangs (a futex wait inside a native library, seen under
    # CPU load) cannot keep the process alive past it
    first = STOPS["signum"] is None
    STOPS["signum"], STOPS["handled"] = signum, True
    if first:
        timer = threading.Timer(STOP_GRACE_S, os._exit, (128 + signum,))
        timer.daemon = True
        timer.start()
    raise Stopped(signal.Signals(signum).name, signum)


def install_stop_handlers() -> None:
    signal.signal(signal.SIGTERM, _raise_stopped)
    signal.signal(signal.SIGINT, _raise_stopped)
    redeliver_swallowed_stops()


def die_with_parent() -> None:
    """Have the kernel send SIGTERM to this process when its parent exits (Linux)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        raise Stopped("parent exited")


def settle_heap() -> None:
    """Call once set-up is done: what it built (modules, the scenario, the node objects)
    lives as long as the process, so move it out of the cyclic garbage collector's
    generations (``gc.freeze``, O(1)). A full collection in the loop then walks only
    what the loop made instead of ~10^5 long-lived objects (a 15-25 ms pause, measured
    in a plant: a missed real-time deadline). No ``gc.collect()`` first: in a forked
    node it would write to every object inherited from the harness (copy-on-write)."""
    gc.freeze()


def raise_priority(priority: int, name: str) -> str:
    """Real time: run this thread, and the threads it starts from now on, under
    SCHED_FIFO at ``priority`` (1-99; 0 leaves normal scheduling), so a wake-up for the
    next tick preempts any ordinary process (the loops block between ticks, and the
    kernel keeps 5 % of each second for others: sched_rt_runtime_us). Refused (an
    unprivileged user), the process says so and goes on. Returns what it got, for the
    node's statistics: "SCHED_FIFO <p>", "normal" or "normal (SCHED_FIFO <p> refused)"."""
    if priority <= 0:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:   # PermissionError: no CAP_SYS_NICE / rtprio
        print(f"{name}: real-time priority {priority} refused ({exc}); running at normal "
              "priority (run.realtime_priority = 0 silences this)", file=sys.stderr, flush=True)
        return f"normal (SCHED_FIFO {priority} refused)"
    return f"SCHED_FIFO {priority}"


def mark_ready(run_dir: Path | None, name: str) -> None:
    """Create ``<run_dir>/ready/<name>`` (the harness waits for these)."""
    if run_dir is None:
        return
    ready = Path(run_dir) / "ready"
    ready.mkdir(parents=True, exist_ok=True)
    (ready / name).write_text(str(os.getpid()))

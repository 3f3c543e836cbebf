"""Life cycle of a node process: die with the harness, stop cleanly on SIGTERM/SIGINT,
tell the harness when it is ready. No orphans: a supervised child asks the kernel to
SIGTERM it when its parent dies (Linux prctl PR_SET_PDEATHSIG), and every process
loop also gives up after a bounded time without progress.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from pathlib import Path

PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """Raised in the main thread when the process is asked to stop (SIGTERM, SIGINT)."""


STOP_GRACE_S = 5.0   # after a stop request the process is gone within this, whatever hangs


def _raise_stopped(signum, frame):
    # the cleanup this starts (rows to disk, sockets and Zenoh sessions closed) gets
    # STOP_GRACE_S; a close that hangs (a futex wait inside a native library, seen under
    # CPU load) cannot keep the process alive past it
    timer = threading.Timer(STOP_GRACE_S, os._exit, (128 + signum,))
    timer.daemon = True
    timer.start()
    raise Stopped(signal.Signals(signum).name)


def install_stop_handlers() -> None:
    signal.signal(signal.SIGTERM, _raise_stopped)
    signal.signal(signal.SIGINT, _raise_stopped)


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


def mark_ready(run_dir: Path | None, name: str) -> None:
    """Create ``<run_dir>/ready/<name>`` (the harness waits for these)."""
    if run_dir is None:
        return
    ready = Path(run_dir) / "ready"
    ready.mkdir(parents=True, exist_ok=True)
    (ready / name).write_text(str(os.getpid()))

"""``cpf collect RUN_DIR``: finish the run directory of a multi-process run whose
``cpf run`` was killed (SIGKILL, a crash of the machine's session, ...).

Such a run's processes got SIGTERM from the kernel when their parent died
(PR_SET_PDEATHSIG) and wrote their rows (``raw/<process>.f64``, appended as they went)
and statistics, but nobody merged them. This merges them exactly as ``cpf run`` would
have (timeseries.csv, estimates.csv, metrics.json, no figures), with ``status`` =
``failed: cpf run was killed at ...; merged by cpf collect``. It refuses, naming the
reason (exit 2), anything else: a directory not made by ``cpf run``, a run that ended
(its metrics.json says how), one whose ``cpf run`` is still alive, an in-process run
(whose rows are already in timeseries.csv), or one without rows to merge.
"""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

from runtime.errors import ConfigError


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read()
    except OSError:
        return False
    return b"cpf.cli" in cmdline or b"cpf" in cmdline


def collect_command(args) -> int:
    from runtime.config import load_scenario
    from cpf.run_command import summary, write_outputs, writer
    from sil.runner.multiprocess import collect
    from sil.results.outputs import MARKER

    run_dir = Path(args.run_dir)
    if not (run_dir / MARKER).is_file():
        raise ConfigError(f"{run_dir}: not a run directory (no {MARKER} in it)")
    try:
        status = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{run_dir}/metrics.json: unreadable ({exc})") from None
    if status.get("status") != "running":
        raise ConfigError(f"{run_dir}: the run ended ({status.get('status')!r}); nothing to collect")
    if isinstance(status.get("pid"), int) and _alive(status["pid"]):
        raise ConfigError(f"{run_dir}: its cpf run (pid {status['pid']}) is still running")
    mode = status.get("mode")
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"{run_dir}: mode {mode!r}: only lockstep and real-time runs leave "
                          "rows to merge (an in-process run streams its rows itself)")
    if not (run_dir / "raw").is_dir():
        raise ConfigError(f"{run_dir}: no raw/ rows to merge")
    loaded = load_scenario(run_dir / "scenario.resolved.toml")
    why = f"failed: cpf run was killed (pid {status.get('pid')}); merged by cpf collect"
    try:
        result = collect(loaded, mode, run_dir, why, writer(run_dir, loaded))
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{run_dir}: the processes' rows cannot be merged ({exc})") from None
    metrics = write_outputs(run_dir, loaded, result, SimpleNamespace(mode=mode, no_plots=True))
    if "formation_error_rms_m" in metrics:
        print(summary(run_dir, metrics))
    print(f"cpf: collected {metrics['sim_time_s']:g} s of sim time into {run_dir} "
          f"(status: {metrics['status']})")
    return 0

"""Peak memory of ``cpf run`` against run length (the recording streams to disk).

    python tools/bench_memory.py [--durations 1000,100000] [--mode inprocess] [--no-plots]

Each duration is one ``cpf run`` of the paper scenario (configs/paper/strategy2-event.toml)
in its own process, so the peak resident set size (``ru_maxrss`` of the child) is that
run's alone; the runs go one after the other and the ratio to the first is printed.
The run directories are made in a temporary folder and removed afterwards (a 1e5 s run
writes about 1.2 GB of timeseries.csv).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "configs" / "paper" / "strategy2-event.toml"


def peak_rss_mb(argv: list[str]) -> tuple[float, float, int]:
    """(peak RSS [MB], wall [s], exit status) of one child process."""
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:   # child: exec, so its ru_maxrss is the run's alone
        os.execv(sys.executable, [sys.executable, *argv])
    _, status, usage = os.wait4(pid, 0)
    return usage.ru_maxrss / 1024.0, time.perf_counter() - t0, os.waitstatus_to_exitcode(status)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="1000,100000", help="run lengths [s], comma-separated")
    ap.add_argument("--mode", default="inprocess", choices=["inprocess", "lockstep"])
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    durations = [float(d) for d in args.durations.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in durations:
            out = Path(tmp) / f"run-{d:g}"
            cmd = ["-m", "cpf.cli", "run", str(SCENARIO), "--mode", args.mode, "--quiet",
                   "--duration", repr(d), "--out", str(out)] + (["--no-plots"] if args.no_plots else [])
            rss, wall, code = peak_rss_mb(cmd)
            size = (out / "timeseries.csv").stat().st_size / 1e6 if out.exists() else 0.0
            status = json.loads((out / "metrics.json").read_text())["status"] if code == 0 else f"exit {code}"
            rows.append({"duration_s": d, "peak_rss_mb": round(rss, 1), "wall_s": round(wall, 1),
                         "timeseries_mb": round(size, 1), "status": status})
            print(f"{d:>10g} s: peak RSS {rss:7.1f} MB  ({rss / rows[0]['peak_rss_mb']:.3f}x the "
                  f"first)  wall {wall:6.1f} s  timeseries {size:8.1f} MB  {status}", flush=True)
            shutil.rmtree(out, ignore_errors=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    os.chdir(ROOT)
    sys.exit(main())

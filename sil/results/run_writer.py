"""Recording that streams to the run directory while the run goes (bounded memory).

``RunWriter`` takes the rows a run makes (the ``Recorder`` interface: ``add``,
``add_estimates``) and, every ``CHUNK_TICKS`` whole ticks, appends them to
timeseries.csv and estimates.csv (flushed, so even a killed run leaves what it had
up to the last chunk) and reduces them into ``RunStats`` and ``DesyncStats``. Only
one chunk is ever held. The CSV bytes are those ``Recorder.write_csv`` writes.
"""
from __future__ import annotations

import csv
import ctypes
import signal
import threading
from contextlib import contextmanager
from pathlib import Path

from sil.results.metrics import DesyncStats
from sil.results.record import COLUMNS, ESTIMATE_COLUMNS
from sil.results.run_stats import CHUNK_TICKS, RunStats, chunks_of_rows


def _malloc_trim():
    try:
        return ctypes.CDLL(None).malloc_trim   # glibc
    except (OSError, AttributeError):
        return None


_TRIM = _malloc_trim()


def release_free_memory() -> None:
    """Hand the C heap's free pages back to the system after a chunk: the chunk's
    arrays come and go, and glibc keeps what they freed, so the resident set would
    creep up with run length although nothing live grows (tracemalloc shows none)."""
    if _TRIM is not None:
        _TRIM(0)


@contextmanager
def uninterrupted():
    """Defer SIGINT / SIGTERM (Ctrl-C, the harness's stop) until the block is done, so
    an interrupt never lands between writing rows and counting them. Python runs
    signal handlers in the main thread whichever thread the signal hit, so the
    handlers are swapped for one that only notes the signal; the note is replayed
    after the block. Off the main thread this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in sigs}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for signum in caught[:1]:   # as if it came now
            handler = old[signum]
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


class RunWriter:
    """A ``Recorder`` that writes as it goes; ``finish()`` gives the metrics."""

    def __init__(self, out: Path, loaded, planned_ticks: int):
        self.out = Path(out)
        self.n = len(loaded.scenario.vehicles)
        self.rows: list[tuple] = []        # the current chunk only
        self.estimates: list[tuple] = []
        self.ticks_written = 0
        scratch = self.out / "raw-stats"
        self.stats = RunStats(loaded, planned_ticks, scratch)
        self.desync = DesyncStats(scratch)
        self._ts = (self.out / "timeseries.csv").open("w", newline="")
        self._est = (self.out / "estimates.csv").open("w", newline="")
        self._ts_csv = csv.writer(self._ts, lineterminator="\n")
        self._est_csv = csv.writer(self._est, lineterminator="\n")
        self._ts_csv.writerow(COLUMNS)
        self._est_csv.writerow(ESTIMATE_COLUMNS)
        self._chunk_rows = CHUNK_TICKS * self.n

    def add(self, t_s: float, vehicle: int, truth, telemetry) -> None:
        if len(self.rows) >= self._chunk_rows:   # the previous tick is whole, estimates too
            self._flush(len(self.rows))
        self.rows.append((t_s, vehicle, *truth, *telemetry))

    def add_estimates(self, t_s: float, vehicle: int, blocks) -> None:
        for nb, own, other in blocks:
            self.estimates.append((t_s, vehicle, nb, own, other))

    def whole_ticks(self, n_vehicles: int) -> int:
        return self.ticks_written + len(self.rows) // n_vehicles

    def trim_to_whole_ticks(self, n_vehicles: int) -> None:
        """Nothing to do now: ``finish`` drops a tick not every vehicle finished."""

    def _flush(self, n_rows: int) -> None:
        with uninterrupted():
            self._write(n_rows)

    def _write(self, n_rows: int) -> None:
        rows, self.rows = self.rows[:n_rows], self.rows[n_rows:]
        if not rows:
            return
        last_t = rows[-1][0]
        est = [e for e in self.estimates if e[0] <= last_t]
        self.estimates = [e for e in self.estimates if e[0] > last_t]
        self._ts_csv.writerows(rows)
        self._est_csv.writerows(est)
        self._ts.flush()
        self._est.flush()
        for chunk in chunks_of_rows(rows, self.n):
            self.stats.add_chunk(chunk)
        self.desync.add(est)
        self.ticks_written += len(rows) // self.n
        release_free_memory()

    def finish(self) -> dict:
        """Write the last whole ticks (a tick not every vehicle finished is dropped, as
        ``Recorder.trim_to_whole_ticks``), close the files; the metrics, or {} if no
        tick was recorded."""
        whole = len(self.rows) - len(self.rows) % self.n
        if whole < len(self.rows):
            cut_t = self.rows[whole][0]
            self.estimates = [e for e in self.estimates if e[0] < cut_t]
        self._flush(whole)
        self._ts.close()
        self._est.close()
        try:
            if self.ticks_written == 0:
                return {}
            return {**self.stats.metrics(), **self.desync.result()}
        finally:
            self.stats.close()
            self.desync.close()
            scratch = self.out / "raw-stats"
            if scratch.is_dir() and not any(scratch.iterdir()):
                scratch.rmdir()

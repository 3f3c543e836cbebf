"""Recording streams to disk: the streamed run equals the in-memory one,
memory held is one chunk, figures are decimated without losing a broadcast, a node's
rows survive its death up to its last block, and a killed `cpf run` leaves its rows."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import PAPER, ROOT
from runtime.config import load_scenario
from runtime.node_io import RowLog, read_rows
from sil.results import run_stats
from sil.runner.inprocess import simulate
from sil.results.metrics import order_statistic
from sil.results.outputs import analyse
from sil.results.record import COLUMNS
from sil.results.run_writer import RunWriter

SCENARIO = PAPER / "strategy2-event.toml"


def test_streamed_run_equals_in_memory_run_across_chunks(tmp_path):
    """300 s = 3 chunks of 1000 ticks: same CSV bytes, same metrics, one chunk held."""
    loaded = load_scenario(SCENARIO, ["run.duration_s=300.0", "run.seed=2"])
    mem = simulate(loaded)
    _, expected = analyse(loaded, mem.recorder, mode="inprocess", wall_time_s=1.0,
                          sim_time_s=mem.sim_time_s, saturated_steps=mem.saturated_steps,
                          plant_steps=mem.plant_steps)
    writer = RunWriter(tmp_path, loaded, 3000)
    held = []
    add = writer.add

    def spy(*a):
        held.append(len(writer.rows))
        add(*a)
    writer.add = spy
    streamed = simulate(loaded, recorder=writer)
    got = writer.finish()
    assert max(held) <= run_stats.CHUNK_TICKS * 3        # never more than one chunk in memory
    assert streamed.sim_time_s == mem.sim_time_s == pytest.approx(300.0)
    mem.recorder.write_csv(tmp_path / "mem.csv")
    mem.recorder.write_estimates_csv(tmp_path / "mem-est.csv")
    assert (tmp_path / "timeseries.csv").read_bytes() == (tmp_path / "mem.csv").read_bytes()
    assert (tmp_path / "estimates.csv").read_bytes() == (tmp_path / "mem-est.csv").read_bytes()
    assert {k: expected[k] for k in got} == got
    assert not (tmp_path / "raw-stats").exists()          # scratch files removed


def test_figures_are_decimated_but_keep_every_broadcast(tmp_path, monkeypatch):
    """With at most 100 plotted ticks of a 1000-tick run, each plotted tick carries the
    broadcasts of its stride: a stride with a broadcast shows one, and only those do."""
    monkeypatch.setattr(run_stats, "PLOT_TICKS", 100)
    loaded = load_scenario(SCENARIO, ["run.duration_s=100.0"])
    writer = RunWriter(tmp_path, loaded, 1000)
    simulate(loaded, recorder=writer)
    metrics = writer.finish()
    p = writer.stats.plot_columns()
    assert writer.stats.stride == 10 and len(p["t"]) == 100
    rows = np.loadtxt(tmp_path / "timeseries.csv", delimiter=",", skiprows=1)
    sent = rows[:, COLUMNS.index("broadcast")].reshape(-1, 3) > 0.5
    assert sent.sum() == metrics["broadcasts_total"] > 0
    per_stride = sent.reshape(100, 10, 3).any(axis=1)
    assert np.array_equal(p["sent"], per_stride)


@pytest.mark.parametrize("kind", ["exponential", "mostly_zero", "few_values", "one_value"])
def test_order_statistic_is_exact(kind):
    rng = np.random.default_rng(len(kind))
    n = 200_000
    v = {"exponential": rng.exponential(size=n),
         "mostly_zero": np.where(rng.random(n) < 0.995, 0.0, rng.random(n) * 1e3),
         "few_values": rng.integers(0, 5, n) * 1e-9,
         "one_value": np.full(n, 0.25)}[kind]
    ref = np.sort(v)
    for k in (0, int(0.99 * n), n - 1, int(rng.integers(0, n))):
        assert order_statistic(v, k) == ref[k]


def test_node_rows_survive_up_to_the_last_block(tmp_path):
    log = RowLog(tmp_path, "plant-1")
    for k in range(int(2.5 * RowLog.BLOCK)):
        log.append((k, k * 0.5, -1e-300, 7.0))
    # the node dies here (no close): two whole blocks are on disk
    on_disk = np.fromfile(tmp_path / "raw" / "plant-1.f64", dtype="<f8").reshape(-1, 4)
    assert len(on_disk) == 2 * RowLog.BLOCK and on_disk[-1, 0] == 2 * RowLog.BLOCK - 1
    log.close({"steps": 3})
    rows, stats = read_rows(tmp_path, "plant-1")
    assert rows.shape == (int(2.5 * RowLog.BLOCK), 4) and stats["steps"] == 3
    assert rows[123, 1] == 61.5 and rows[0, 2] == -1e-300     # float64, exact


def test_empty_node_log_reads_back_empty(tmp_path):
    RowLog(tmp_path, "estimates-2").close({})
    rows, _ = read_rows(tmp_path, "estimates-2")
    assert rows.size == 0


def test_killed_cpf_run_leaves_rows_and_says_it_was_running(tmp_path):
    """SIGKILL cannot be handled: what was streamed stays, metrics.json says 'running'
    with the pid that is gone, and every complete line of the timeseries parses."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                             "--mode", "inprocess", "--duration", "5000", "--out", str(out),
                             "--quiet", "--no-plots"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        ts = out / "timeseries.csv"
        while time.monotonic() < deadline:
            if ts.exists() and ts.stat().st_size > 2_000_000:   # a few chunks written
                break
            assert proc.poll() is None, "the run ended by itself"
            time.sleep(0.1)
        else:
            pytest.fail("no rows streamed within 120 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    status = json.loads((out / "metrics.json").read_text())
    assert status["status"] == "running" and status["pid"] == proc.pid
    with (out / "timeseries.csv").open() as f:
        lines = list(csv.reader(f))
    assert tuple(lines[0]) == COLUMNS
    whole = [r for r in lines[1:] if len(r) == len(COLUMNS)]
    assert len(whole) >= run_stats.CHUNK_TICKS * 3
    assert all(len(r) == len(COLUMNS) for r in lines[1:-1])   # only the last may be cut
    ticks = len(whole) // 3
    assert np.allclose([float(r[0]) for r in whole[:3 * ticks:3]], np.arange(ticks) * 0.1)
    assert not os.path.exists(f"/proc/{proc.pid}")


def test_interrupted_inprocess_run_keeps_streamed_rows(tmp_path):
    """SIGINT (Ctrl-C) once a long in-process run has streamed its first chunk: status
    interrupted, every whole tick kept (also those after the last chunk), metrics
    computed over what was recorded."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                             "--mode", "inprocess", "--duration", "5000", "--out", str(out),
                             "--quiet", "--no-plots"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ts, deadline = out / "timeseries.csv", time.monotonic() + 120
    while not (ts.exists() and ts.stat().st_size > 100_000) and time.monotonic() < deadline:
        assert proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    m = json.loads((out / "metrics.json").read_text())
    rows = sum(1 for _ in (out / "timeseries.csv").open()) - 1
    assert m["status"] == "interrupted"
    assert rows == round(m["sim_time_s"] * 10) * 3 >= run_stats.CHUNK_TICKS * 3
    assert m["broadcasts_total"] >= 0 and m["formation_error_rms_m"] > 0


def _node_logs(run_dir, ids, last_tick):
    """Raw rows as the nodes write them: plant (tick + 6 truth), autopilot (tick +
    telemetry), estimates (tick, neighbour, own, other); ``last_tick[name]`` cuts one short."""
    from autopilot.node import Telemetry
    for i in ids:
        for name, width in ((f"plant-{i}", 7), (f"autopilot-{i}", 1 + len(Telemetry.FIELDS)),
                            (f"estimates-{i}", 4)):
            log = RowLog(run_dir, name)
            for k in range(last_tick.get(name, 199) + 1):
                log.append((k, *([float(i)] * (width - 1))))
            log.close({})


def test_merge_joins_on_ticks_every_node_has_and_names_a_record_stopping_short(tmp_path):
    from sil.runner.multiprocess import merge_rows, stopped_short
    from sil.results.record import Recorder
    _node_logs(tmp_path, (1, 2, 3), {"autopilot-2": 149})
    rec = Recorder()
    stats = merge_rows(tmp_path, (1, 2, 3), 100_000, rec)
    assert rec.whole_ticks(3) == 150 and [r[1] for r in rec.rows[:6]] == [1, 2, 3, 1, 2, 3]
    assert rec.rows[-1][0] == pytest.approx(14.9)
    why = stopped_short(stats, 200, 100_000)
    assert why.startswith("failed:") and "autopilot-2 at t = 15 s" in why and "plant" not in why
    assert stopped_short(stats, 150, 100_000) is None


def test_ledger_streamed_in_batches_equals_the_sorted_whole(tmp_path):
    """take_settled batches (as a long run makes them) concatenate to sorted_ledger();
    the channel keeps only what is unsettled; counts cover every record."""
    loaded = load_scenario(PAPER / "strategy2-delay-taumax.toml", ["run.duration_s=200.0"])
    whole = simulate(loaded).channel
    batches, sizes = [], []
    part = simulate(loaded, ledger=lambda records: (batches.extend(records),
                                                    sizes.append(len(records))))
    part_rest = part.channel.take_settled(float("inf"))
    assert [r.as_dict() for r in batches + part_rest] == [r.as_dict() for r in whole.sorted_ledger()]
    assert len(sizes) == 2 and sizes[1] > 0 and len(part_rest) < len(whole.ledger)
    assert part.channel.counts() == whole.counts()
    assert part.channel.ledger == []


def test_an_interrupt_during_a_flush_waits_for_its_end():
    from sil.results.run_writer import uninterrupted
    done = []
    with pytest.raises(KeyboardInterrupt):
        with uninterrupted():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)          # the handler would have run here
            done.append("written and counted")
    assert done == ["written and counted"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored


def test_order_statistic_reads_a_scratch_file_in_blocks(tmp_path, monkeypatch):
    from sil.results.metrics import ScratchArray, ScratchColumn
    monkeypatch.setattr(ScratchColumn, "BLOCK", 1000)
    rng = np.random.default_rng(5)
    values = np.where(rng.random(50_000) < 0.9, 0.0, rng.exponential(size=50_000))
    scratch = ScratchArray(tmp_path / "v.f64", 1)
    for block in np.array_split(values, 7):
        scratch.append(block)
    col = scratch.column()
    assert len(col) == 50_000 and col.max() == values.max() and col.min() == 0.0
    for k in (0, 44_999, 49_500, 49_999):
        assert order_statistic(col, k) == np.sort(values)[k]
    assert np.array_equal(scratch.rows(49_990)[:, 0], values[49_990:])
    scratch.close()
    assert not (tmp_path / "v.f64").exists()


@pytest.mark.parametrize("metrics,named", [
    ("{garbage", "unreadable"),
    ('{"status": "completed"}', "the run ended"),
    ('{"status": "running", "mode": "inprocess"}', "in-process"),
    ('{"status": "running", "mode": "lockstep"}', "no raw/"),
])
def test_cpf_collect_refuses_what_it_cannot_merge(tmp_path, capsys, metrics, named):
    from cpf.cli import main
    (tmp_path / ".cpf-run").write_text("made by cpf run\n")
    (tmp_path / "metrics.json").write_text(metrics)
    assert main(["collect", str(tmp_path)]) == 2
    assert named in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [".cpf-run", "metrics.json"]

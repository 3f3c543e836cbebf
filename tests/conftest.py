"""Shared fixtures: the paper scenarios, run once per session in one process."""
from __future__ import annotations

import signal
from pathlib import Path

import pytest

# A test run started in the background of a non-interactive shell (``pytest &``)
# inherits SIGINT ignored, and so would every cpf process the tests start: the Ctrl-C
# tests need Python's default handling, which a user's terminal gives.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper"


def run_paper(name: str, seed: int, *extra: str):
    """Simulate configs/paper/<name>.toml in process; return (metrics, recorder)."""
    from runtime.config import load_scenario
    from sil.runner.inprocess import simulate
    from sil.results.outputs import analyse

    loaded = load_scenario(PAPER / f"{name}.toml", [f"run.seed={seed}", *extra])
    result = simulate(loaded)
    _, metrics = analyse(loaded, result.recorder, mode="inprocess",
                            wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
                            saturated_steps=result.saturated_steps,
                            plant_steps=result.plant_steps)
    return metrics, result


@pytest.fixture(scope="session")
def paper_runs():
    """metrics of the four paper scenarios for seeds 1-3 (about 10 s in all)."""
    names = ("strategy1-event", "strategy2-event", "strategy2-continuous",
             "strategy2-periodic")
    return {(n, s): run_paper(n, s)[0] for n in names for s in (1, 2, 3)}


def deliver_due(flight: list, t_us: int, coordinators: dict, t: float):
    """Hand the coordinators every message of ``flight`` due by ``t_us``, in order.
    ``flight`` holds (due_us, order, kind "state" | "ack", src, dst, fields); returns
    (what is still in flight, STATE messages delivered, ACKs delivered)."""
    due = sorted(m for m in flight if m[0] <= t_us)
    states = acks = 0
    for _, _, kind, src, dst, f in due:
        if kind == "state":
            coordinators[dst].receive_state(src, f[0], f[1], f[2], t)
            states += 1
        else:
            coordinators[dst].receive_ack(src, f[0], t, f[1])
            acks += 1
    return [m for m in flight if m[0] > t_us], states, acks

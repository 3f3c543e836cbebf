"""Seeded channel impairments of one directed link: delay, loss, outages, rate.

Every random draw comes from the link's own ``numpy.random.Generator`` (seeded from
the scenario seed and the link), in the order that link's messages are submitted,
so a run is reproducible whatever order the router sees different senders in.
Times are sim seconds. Each check returns a drop reason or None; the order of the
checks is fixed (outage, rate, loss, then the delay draw) and documented in
``Link.decide``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SOUND_SPEED_MPS = 1500.0


@dataclass(frozen=True)
class FixedDelay:
    value_s: float

    def draw(self, rng, t_s: float, range_m: float) -> float:
        return self.value_s

    def minimum(self) -> float:
        return self.value_s


@dataclass(frozen=True)
class UniformDelay:
    low_s: float
    high_s: float

    def draw(self, rng, t_s: float, range_m: float) -> float:
        return float(rng.uniform(self.low_s, self.high_s))

    def minimum(self) -> float:
        return self.low_s


@dataclass(frozen=True)
class TruncatedNormalDelay:
    """Normal(mean, std) restricted to [low, high] by rejection (exact truncation)."""

    mean_s: float
    std_s: float
    low_s: float
    high_s: float

    def draw(self, rng, t_s: float, range_m: float) -> float:
        for _ in range(10_000):
            x = float(rng.normal(self.mean_s, self.std_s))
            if self.low_s <= x <= self.high_s:
                return x
        raise RuntimeError("truncated normal: [low, high] holds almost no probability")

    def minimum(self) -> float:
        return self.low_s


@dataclass(frozen=True)
class DistanceDelay:
    """base + range / sound speed: acoustic propagation over the true range [m]."""

    base_s: float
    sound_speed_mps: float = SOUND_SPEED_MPS

    def draw(self, rng, t_s: float, range_m: float) -> float:
        return self.base_s + range_m / self.sound_speed_mps

    def minimum(self) -> float:
        return self.base_s


@dataclass(frozen=True)
class ScheduledDelay:
    """Piecewise in time: ``pieces`` = ((t_from_s, model), ...), sorted, first at 0."""

    pieces: tuple

    def _at(self, t_s: float):
        current = self.pieces[0][1]
        for t_from, model in self.pieces:
            if t_s >= t_from:
                current = model
        return current

    def draw(self, rng, t_s: float, range_m: float) -> float:
        return self._at(t_s).draw(rng, t_s, range_m)

    def minimum(self) -> float:
        return min(m.minimum() for _, m in self.pieces)


@dataclass(frozen=True)
class NoLoss:
    def lost(self, rng, state: dict) -> bool:
        return False


@dataclass(frozen=True)
class BernoulliLoss:
    """Independent loss with probability p per message."""

    p: float

    def lost(self, rng, state: dict) -> bool:
        return bool(rng.random() < self.p)


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Two-state bursty loss: Good/Bad with per-message transition probabilities
    p_gb (Good->Bad) and p_bg (Bad->Good), loss probability loss_good / loss_bad.
    Stationary P(Bad) = p_gb / (p_gb + p_bg); mean burst length 1 / p_bg messages."""

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def lost(self, rng, state: dict) -> bool:
        bad = state.get("bad", False)
        bad = (rng.random() >= self.p_bg) if bad else (rng.random() < self.p_gb)
        state["bad"] = bad
        return bool(rng.random() < (self.loss_bad if bad else self.loss_good))

    def loss_rate(self) -> float:
        pb = self.p_gb / (self.p_gb + self.p_bg)
        return pb * self.loss_bad + (1.0 - pb) * self.loss_good


@dataclass
class Link:
    """The impairments of one directed link and its private random stream."""

    delay: object
    loss: object
    rng: np.random.Generator
    outages: tuple = ()               # ((start_s, end_s), ...): nothing gets through
    max_rate_hz: float | None = None  # at most this many messages per second pass
    state: dict = field(default_factory=dict)

    def decide(self, t_send_s: float, range_m: float = math.nan) -> tuple[str | None, float]:
        """(drop reason or None, delay [s]) for a message sent at ``t_send_s``.

        Checks in order: 1 outage, 2 rate limit, 3 loss (its draw), 4 delay (its draw).
        A message dropped at an earlier check makes no later draw.
        """
        for start, end in self.outages:
            if start <= t_send_s < end:
                return "outage", 0.0
        if self.max_rate_hz is not None:  # the modem's slot is used even if the message is lost
            last = self.state.get("last_pass_s")
            if last is not None and t_send_s - last < 1.0 / self.max_rate_hz - 1e-9:
                return "rate_limit", 0.0
            self.state["last_pass_s"] = t_send_s
        if self.loss.lost(self.rng, self.state):
            return "loss", 0.0
        return None, self.delay.draw(self.rng, t_send_s, range_m)

"""Telemetry stream rates of one link, as a flight controller keeps them.

Each stream (a MAVLink message name) has a rate [Hz]; 0 stops it. A stream is due
when at least one period has passed since it was last sent, on whatever clock the
link runs (sim time for the companion link, the wall clock for a ground station in
lockstep). Pure: time is passed in.
"""
from __future__ import annotations

MAX_RATE_HZ = 50.0


class StreamRates:
    def __init__(self, defaults: dict[str, float]):
        for name, hz in defaults.items():
            _check(name, hz)
        self.defaults = dict(defaults)
        self.rates = dict(defaults)
        self._last: dict[str, float] = {}

    def set_rate(self, name: str, hz: float) -> None:
        """Rate of one stream [Hz]: 0 stops it; a negative value restores its default."""
        if hz < 0:
            hz = self.defaults.get(name, 0.0)
        _check(name, hz)
        self.rates[name] = hz

    def set_default(self, name: str, hz: float) -> None:
        """A new default (a parameter changed): applies unless the link set its own rate."""
        _check(name, hz)
        if self.rates.get(name) == self.defaults.get(name):
            self.rates[name] = hz
        self.defaults[name] = hz

    def due(self, now_s: float) -> list[str]:
        """The streams to send at ``now_s`` (their send times are recorded)."""
        out = []
        for name, hz in self.rates.items():
            if hz <= 0.0:
                continue
            last = self._last.get(name)
            # 5 % of a period early still counts: a caller at exactly the stream's rate
            # (a 10 Hz stream polled by a 10 Hz loop) must not skip every other period
            if last is None or now_s - last >= 0.95 / hz:
                # keep the phase: advance by whole periods, never drift behind now
                self._last[name] = now_s if last is None or now_s - last > 2.0 / hz else last + 1.0 / hz
                out.append(name)
        return out


def _check(name: str, hz: float) -> None:
    if not (0.0 <= hz <= MAX_RATE_HZ):
        raise ValueError(f"{name}: rate {hz} Hz out of range 0..{MAX_RATE_HZ:g}")

"""Whether a stock vehicle's state arrives at the rate the autopilot asked for.

The autopilot asks for its state streams (MAV_CMD_SET_MESSAGE_INTERVAL) at
``[ardupilot] stream_rate_hz``; something between it and the flight controller may ask
for another rate and win: MAVProxy as the bridge sends REQUEST_DATA_STREAM at its
``--streamrate`` (4 Hz by default) to the vehicle, which then streams at 4 Hz, and
nothing says so. ``StreamRate`` counts the arrivals of one message over windows of
WINDOW_S of wall time and says when the rate falls below SHORT_FRACTION of the rate
asked for, and when it is back.
"""
from __future__ import annotations

WINDOW_S = 5.0          # arrivals counted over this much wall time
SHORT_FRACTION = 0.8    # below this fraction of the rate asked for: too slow


class StreamRate:
    def __init__(self, kind: str, asked_hz: float, start_s: float):
        self.kind, self.asked_hz = kind, asked_hz
        self.window_start, self.count = start_s, 0
        self.short = False
        self.rates: list[float] = []    # measured, one per window (bounded by the run)

    def on_message(self, kind: str, now_s: float) -> None:
        if kind == self.kind:
            self.count += 1

    def news(self, now_s: float) -> str | None:
        """At the end of each window: a text when the rate has fallen short of what was
        asked for, or recovered; else None."""
        span = now_s - self.window_start
        if span < WINDOW_S:
            return None
        rate = self.count / span
        if len(self.rates) < 100_000:
            self.rates.append(round(rate, 2))
        self.window_start, self.count = now_s, 0
        short = rate < SHORT_FRACTION * self.asked_hz
        if short == self.short:
            return None
        self.short = short
        if short:
            return (f"{self.kind} arrives at {rate:.1f} Hz, asked for {self.asked_hz:g} Hz "
                    "(a bridge asking its own rate? MAVProxy: --streamrate=-1)")
        return f"{self.kind} at {rate:.1f} Hz again"

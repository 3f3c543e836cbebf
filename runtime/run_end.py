"""When a run ends (docs/design.md section 5, "The end of a run"): pure, no clock, no I/O.

A run has a fixed duration (``run.duration_s``: ticks 0..n-1) or goes until every
vehicle's virtual target has reached the end of the centre path, capped by
``run.max_duration_s``. Vehicle i *arrives* at the first tick k_i whose step leaves
its coordination state gamma_i >= the centre path's length (gamma is centre-lane arc
length [m], autopilot/core/paths.py); arrival is a fact of the run, never undone. With
K0 = max_i k_i (the last arrival) and L = the lockstep router's lookahead
(comms/router.py: ``channel.min_delay_us() // dt_us``), the last tick run is
K = K0 + L, or the cap's last tick if that comes first. L is what the lockstep router
may already have released when it learns K0, so this end is the same in every mode.

The in-process loop (sil/runner/inprocess.py) and the lockstep router (comms/router.py) both
keep one ``RunEnd`` and feed it arrivals; the recorded run is ticks 0..K.
"""
from __future__ import annotations

from runtime.errors import ConfigError


class RunEnd:
    """``planned_ticks``: the fixed duration's ticks, or the cap's; ``lookahead``: L
    [ticks]; ``until_path_end``: False for a fixed duration (arrivals are still kept,
    for metrics.json, but do not end the run)."""

    def __init__(self, vehicle_ids, planned_ticks: int, lookahead: int, until_path_end: bool):
        if planned_ticks < 1:
            raise ValueError(f"planned_ticks = {planned_ticks}: a run has at least one tick")
        self.ids = tuple(sorted(vehicle_ids))
        self.planned = planned_ticks
        self.lookahead = max(0, lookahead)
        self.until_path_end = until_path_end
        self.arrivals: dict[int, int] = {}   # vehicle id -> arrival tick k_i

    def arrive(self, vehicle_id: int, tick: int) -> None:
        """Vehicle ``vehicle_id``'s target had arrived by ``tick``: the first report counts."""
        if vehicle_id in self.ids and tick >= 0:
            self.arrivals.setdefault(vehicle_id, tick)

    def last_arrival(self) -> int | None:
        """K0, once every vehicle has arrived; None before."""
        if len(self.arrivals) < len(self.ids):
            return None
        return max(self.arrivals.values())

    def last_tick(self) -> int | None:
        """K, the last tick run, once it is decided; None while it is not (a run until
        the path end before every target has arrived, and before the cap)."""
        cap = self.planned - 1
        if not self.until_path_end:
            return cap
        k0 = self.last_arrival()
        return None if k0 is None else min(k0 + self.lookahead, cap)

    def limit(self) -> int:
        """The last tick anything may be released for: K + 1 when decided, else the
        cap's end (nothing due after t_(K+1) is ever released)."""
        k = self.last_tick()
        return self.planned if k is None else k + 1

    def runs(self, tick: int) -> bool:
        """Is ``tick`` part of the run, as far as is known now?"""
        return tick < self.limit()

    def reason(self) -> str:
        """How the run ended (or will end): "duration", "path_end" or "cap"."""
        if not self.until_path_end:
            return "duration"
        k0 = self.last_arrival()
        return "path_end" if k0 is not None and k0 + self.lookahead <= self.planned - 1 else "cap"

    def summary(self, dt_us: int, last_tick: int | None = None) -> dict:
        """metrics.json ``end``: reason, end time t_s = (K + 1) dt [s], the last tick, and
        each arrived vehicle's arrival time (k_i + 1) dt [s], the first sample time at
        which its gamma is >= the path length; ``not_arrived`` lists the others."""
        k = self.last_tick() if last_tick is None else last_tick
        k = self.planned - 1 if k is None else k
        dt = dt_us * 1e-6
        return {"reason": self.reason(), "t_s": round((k + 1) * dt, 6), "last_tick": k,
                "arrivals_s": {str(i): round((t + 1) * dt, 6)
                               for i, t in sorted(self.arrivals.items()) if t <= k},
                "not_arrived": [i for i in self.ids if self.arrivals.get(i, k + 1) > k]}


def check_runnable(scn, mode: str) -> None:
    """ConfigError if a valid scenario still cannot run in ``mode`` (``cpf run``, and ``cpf sweep``
    to refuse a sweep before any run starts)."""
    scn.check_mode(mode)
    key, seconds = ("run.duration_s", scn.run.duration_s) if not scn.until_path_end else \
        ("run.max_duration_s", scn.max_duration_s())
    if seconds * scn.run.control_rate_hz < 1.0:
        raise ConfigError(f"{key} = {seconds} is shorter than one control "
                          f"period (1 / run.control_rate_hz = {1.0 / scn.run.control_rate_hz:g} s)")

"""Arming, modes and failsafes of the SIL vehicle's flight controller.

Pure: time is the ``t_s`` argument [s of sim time]; no I/O, no clock, no randomness.
Every text is ASCII, at most 50 characters (it becomes a STATUSTEXT).

Rules:

- arm: already armed -> ACCEPTED "Already armed", no event. Position not valid ->
  TEMPORARILY_REJECTED "Arm: position not valid" and a "refused" event. Otherwise
  armed, ACCEPTED "Armed", "armed" event.
- disarm: already disarmed -> ACCEPTED "Already disarmed", no event; otherwise
  disarmed, "disarmed" event. Disarming keeps the mode (and any failsafe).
- set_mode(HOLD): always ACCEPTED "Mode HOLD"; a "mode" event if the mode changed,
  and an active failsafe is cleared ("failsafe_cleared": the operator acknowledged).
- set_mode(GUIDED): already GUIDED -> ACCEPTED, no event. Denied ("refused" event)
  while a "companion_heartbeat_lost" failsafe is active and no companion HEARTBEAT
  arrived within heartbeat_timeout_s of t_s. Otherwise GUIDED, any failsafe cleared,
  and the setpoint timer restarts at t_s.
- A failsafe is left only by an explicit set_mode; setpoints in HOLD never re-enter
  GUIDED by themselves.
- HOLD is the vehicle type's hold mode: ArduPilot Rover's HOLD on a surface boat
  (zero references: it stops in the water and drifts with the current), ArduSub's
  POSHOLD on a submarine, where the flight controller (sil/vehicle/flight_controller.py)
  replaces the zero references by station keeping (sil/vehicle/firmware/
  station_keeping.py) while ``holding``: armed and in HOLD, however HOLD was entered
  (a mode command, a failsafe, arming in HOLD).
- check(t_s), only when armed and in GUIDED; the window opens when the vehicle became
  armed-and-GUIDED (the later of GUIDED entry and arming). Heartbeat first:
  t_s - last HEARTBEAT > heartbeat_timeout_s (no HEARTBEAT ever: counted from the
  window's opening). Then setpoint: t_s - max(last setpoint, opening) >
  setpoint_timeout_s. A trigger sets the failsafe cause, HOLD (and disarms if
  action == "disarm"), and logs one "failsafe" event. Comparisons are strict with a
  1e-9 s margin, so float rounding of t_s never fires a timeout early.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

_EPS_S = 1e-9           # float-rounding margin of the timeout comparisons [s]
_TEXT_MAX = 50          # STATUSTEXT payload length [chars]
ACTIONS = ("hold", "disarm")
HEARTBEAT_LOST = "companion_heartbeat_lost"
SETPOINT_TIMEOUT = "setpoint_timeout"


class Mode(enum.IntEnum):
    """Abstract modes; the MAVLink custom_mode numbers are mapped elsewhere."""
    HOLD = 1    # the safe state: the vehicle stops (and a submarine holds its position)
    GUIDED = 2  # setpoints from the companion computer
    MANUAL = 3  # a person's sticks; the SIL has none, so no thrust: the vehicle drifts


class Result(enum.Enum):
    ACCEPTED = "accepted"
    DENIED = "denied"
    FAILED = "failed"
    TEMPORARILY_REJECTED = "temporarily_rejected"


class Outcome(NamedTuple):
    result: Result
    text: str  # human-readable, ASCII, <= 50 chars


class Event(NamedTuple):
    t_s: float  # sim time of the event [s]
    kind: str   # "armed" | "disarmed" | "mode" | "failsafe" | "failsafe_cleared" | "refused"
    text: str   # ASCII, <= 50 chars
    cause: str = ""  # failsafe only: "setpoint_timeout" | "companion_heartbeat_lost"


@dataclass(frozen=True)
class FailsafeConfig:
    setpoint_timeout_s: float   # no valid setpoint for this long in GUIDED -> failsafe [s]
    heartbeat_timeout_s: float  # no companion HEARTBEAT for this long in GUIDED -> failsafe [s]
    action: str = "hold"        # "hold": switch to HOLD; "disarm": HOLD and disarm

    def __post_init__(self) -> None:
        for name in ("setpoint_timeout_s", "heartbeat_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number > 0")
        if self.action not in ACTIONS:
            raise ValueError(f"action = {self.action!r}: must be one of {ACTIONS}")


def status_text(s: str) -> str:
    """Clip to a STATUSTEXT: printable ASCII, at most 50 chars (also used by params)."""
    return "".join(c if " " <= c <= "~" else "?" for c in s)[:_TEXT_MAX]


def _seconds(x: float) -> str:
    """A duration for a text: one decimal ("1.0") unless that would hide digits ("0.05")."""
    return f"{x:.1f}" if round(x, 1) == x else f"{x:g}"


class VehicleState:
    """Holds state between calls; every method is a deterministic function of (state, arguments)."""

    def __init__(self, cfg: FailsafeConfig):
        self.cfg = cfg
        self.armed = False
        self.mode = Mode.HOLD
        self.failsafe: str | None = None
        self.events: list[Event] = []
        self._active_since_s: float | None = None   # became armed-and-GUIDED [s]
        self._last_setpoint_s: float | None = None
        self._last_heartbeat_s: float | None = None

    def set_config(self, cfg: FailsafeConfig) -> None:
        """Parameters changed at run time; takes effect at the next check()."""
        self.cfg = cfg

    def _log(self, t_s: float, kind: str, text: str, cause: str = "") -> Event:
        event = Event(t_s, kind, status_text(text), cause)
        self.events.append(event)
        return event

    def _refuse(self, t_s: float, result: Result, text: str) -> Outcome:
        return Outcome(result, self._log(t_s, "refused", text).text)

    def arm(self, t_s: float, position_valid: bool = True) -> Outcome:
        """Arm the motors; refused while the position estimate is not valid."""
        if self.armed:
            return Outcome(Result.ACCEPTED, "Already armed")
        if not position_valid:
            return self._refuse(t_s, Result.TEMPORARILY_REJECTED, "Arm: position not valid")
        self.armed = True
        self._active_since_s = t_s
        self._log(t_s, "armed", "Armed")
        return Outcome(Result.ACCEPTED, "Armed")

    def disarm(self, t_s: float) -> Outcome:
        """Disarm the motors; the mode and any failsafe stay as they are."""
        if not self.armed:
            return Outcome(Result.ACCEPTED, "Already disarmed")
        self.armed = False
        self._log(t_s, "disarmed", "Disarmed")
        return Outcome(Result.ACCEPTED, "Disarmed")

    def _heartbeat_stale(self, t_s: float) -> bool:
        """No companion HEARTBEAT within heartbeat_timeout_s of t_s (never: stale)."""
        last = self._last_heartbeat_s
        return last is None or t_s - last > self.cfg.heartbeat_timeout_s + _EPS_S

    def set_mode(self, mode: Mode, t_s: float) -> Outcome:
        """Operator/companion mode change; see the module rules."""
        try:
            mode = Mode(mode)
        except ValueError:
            return self._refuse(t_s, Result.DENIED, "Mode change denied: unknown mode")
        if mode == Mode.GUIDED and self.mode == Mode.GUIDED:
            return Outcome(Result.ACCEPTED, "Mode GUIDED")
        if (mode == Mode.GUIDED and self.failsafe == HEARTBEAT_LOST
                and self._heartbeat_stale(t_s)):
            return self._refuse(t_s, Result.DENIED, "Mode change denied: companion lost")
        text = f"Mode {mode.name}"
        if mode != self.mode:
            self.mode = mode
            self._log(t_s, "mode", text)
        if self.failsafe is not None:
            self._log(t_s, "failsafe_cleared", "Failsafe cleared", self.failsafe)
            self.failsafe = None
        if mode == Mode.GUIDED:
            self._active_since_s = t_s
        return Outcome(Result.ACCEPTED, text)

    def on_setpoint(self, t_s: float) -> None:
        """A setpoint that passed the guard arrived at t_s."""
        self._last_setpoint_s = t_s

    def on_companion_heartbeat(self, t_s: float) -> None:
        """A HEARTBEAT from the companion computer arrived at t_s."""
        self._last_heartbeat_s = t_s

    def check(self, t_s: float) -> list[Event]:
        """Evaluate the failsafes at t_s; return the new events (also logged)."""
        if not (self.armed and self.mode == Mode.GUIDED):
            return []
        cfg, since = self.cfg, self._active_since_s
        since = t_s if since is None else since
        last_hb = since if self._last_heartbeat_s is None else self._last_heartbeat_s
        if t_s - last_hb > cfg.heartbeat_timeout_s + _EPS_S:
            return [self._trigger(t_s, HEARTBEAT_LOST, "companion heartbeat lost")]
        last_sp = since if self._last_setpoint_s is None else max(self._last_setpoint_s, since)
        if t_s - last_sp > cfg.setpoint_timeout_s + _EPS_S:
            what = f"no setpoint for {_seconds(cfg.setpoint_timeout_s)} s"
            return [self._trigger(t_s, SETPOINT_TIMEOUT, what)]
        return []

    def _trigger(self, t_s: float, cause: str, what: str) -> Event:
        self.failsafe = cause
        self.mode = Mode.HOLD
        if self.cfg.action == "disarm":
            self.armed = False
        suffix = "HOLD, disarmed" if self.cfg.action == "disarm" else "HOLD"
        return self._log(t_s, "failsafe", f"Failsafe: {what}, {suffix}", cause)

    def references(self, u_d: float, r_d: float) -> tuple[float, float, bool]:
        """(u_ref [m/s], r_ref [rad/s], motors_on) for the inner loop.

        Armed and GUIDED: the companion's (u_d, r_d); armed and HOLD: (0, 0);
        disarmed, or MANUAL (no sticks in the SIL): (0, 0) with the motors off.
        """
        if not self.armed or self.mode == Mode.MANUAL:
            return 0.0, 0.0, False
        if self.mode == Mode.GUIDED:
            return u_d, r_d, True
        return 0.0, 0.0, True

    @property
    def holding(self) -> bool:
        """Armed and in HOLD: the motors run and the hold mode's references apply."""
        return self.armed and self.mode == Mode.HOLD

    @property
    def system_status(self) -> str:
        """"critical" while a failsafe is active (even if disarmed by it), else
        "active" when armed, "standby" when disarmed."""
        if self.failsafe is not None:
            return "critical"
        return "active" if self.armed else "standby"

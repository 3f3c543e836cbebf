"""Path shapes built from a scenario's ``[path]`` table: waypoint routes, circles, and the
lane check against every turn (paper Sec. 2.2: p_d(gamma), gamma = arc length [m]).

Conventions as in autopilot/core/paths.py: local NED (x North, y East), headings from
North toward East, n = t turned +90 deg (to starboard), kappa > 0 turns toward n.

Waypoint route: straight legs through the waypoints, each inner corner rounded by a
circular arc of the turn radius tangent to both legs. The arc starts and ends at the
tangent length T = R tan(|turn| / 2) from the corner, so the path passes *near*, not
through, the inner waypoints: at R (1 / cos(turn / 2) - 1) from them, on the inside of the
turn (0.41 R at a right angle). The first and last waypoints are on the path.

Error messages name the keys of the ``[path]`` table (``waypoints_m[k]``,
``turn_radius_m``); runtime/config_fleet.py prefixes them with ``path.``.
"""
from __future__ import annotations

import math

from autopilot.core.paths import Arc, CompositePath, Line, Segment, lawnmower

MAX_TURN_DEG = 175.0     # a sharper corner has no useful tangent arc (T = R tan(turn/2) -> inf)
MIN_LEG_M = 1e-6         # consecutive waypoints closer than this are "equal" (no direction)
_COLLINEAR_RAD = 1e-9   # a smaller turn is a straight continuation (no arc)
_FIT_SLACK_M = 1e-9      # float slack when the arcs of a leg's two corners just meet


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _fmt(p) -> str:
    return f"[{p[0]:g}, {p[1]:g}]"


def waypoint_corners(points, turn_radius: float):
    """Validate a waypoint route; return (leg headings [rad], corner turns [rad], tangent
    lengths [m]) with turns[k] at waypoint k (0 at both ends; > 0 turns toward n).

    ValueError names the offending waypoint index, its value and what is allowed.
    """
    pts = [tuple(map(float, p)) for p in points]
    if len(pts) < 2:
        raise ValueError(f"waypoints_m has {len(pts)} waypoint(s): at least 2 are needed")
    if not (math.isfinite(turn_radius) and turn_radius > 0):
        raise ValueError(f"turn_radius_m = {turn_radius}: must be a positive finite number")
    for k, p in enumerate(pts):
        if len(p) != 2 or not all(math.isfinite(c) for c in p):
            raise ValueError(f"waypoints_m[{k}] = {list(p)}: must be two finite numbers [x, y]")
    headings = []
    for k in range(len(pts) - 1):
        dx, dy = pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1]
        if math.hypot(dx, dy) < MIN_LEG_M:
            raise ValueError(f"waypoints_m[{k + 1}] = {_fmt(pts[k + 1])} equals waypoints_m[{k}]"
                             f" = {_fmt(pts[k])}: consecutive waypoints must differ (by at "
                             f"least {MIN_LEG_M:g} m)")
        headings.append(math.atan2(dy, dx))
    turns = [0.0] + [_wrap(headings[k] - headings[k - 1]) for k in range(1, len(headings))] + [0.0]
    turns = [0.0 if abs(t) < _COLLINEAR_RAD else t for t in turns]
    for k in range(1, len(pts) - 1):
        if abs(math.degrees(turns[k])) >= MAX_TURN_DEG:
            raise ValueError(
                f"waypoints_m[{k}] = {_fmt(pts[k])}: the route turns {abs(math.degrees(turns[k])):.1f}"
                f" deg there; a corner must turn less than {MAX_TURN_DEG:g} deg (a reversal "
                "has no tangent arc: use type = 'lawnmower' for U-turns)")
    tangents = [turn_radius * math.tan(abs(t) / 2.0) for t in turns]
    for k in range(len(pts) - 1):
        leg = math.dist(pts[k], pts[k + 1])
        need = tangents[k] + tangents[k + 1]
        if need > leg + _FIT_SLACK_M:
            tans = math.tan(abs(turns[k]) / 2.0) + math.tan(abs(turns[k + 1]) / 2.0)
            raise ValueError(
                f"waypoints_m[{k}] = {_fmt(pts[k])} -> waypoints_m[{k + 1}] = {_fmt(pts[k + 1])}: "
                f"the leg is {leg:.2f} m long but the corner arcs of turn_radius_m = "
                f"{turn_radius:g} at its ends need {need:.2f} m of it (R tan(|turn|/2) per "
                f"corner); allowed: turn_radius_m <= {leg / tans:.2f} here, or a longer leg "
                "or a gentler turn")
    return headings, turns, tangents


def waypoint_path(points, turn_radius: float) -> CompositePath:
    """Straight legs through ``points`` ([[x, y], ...], NED [m]) with every inner corner
    rounded by an arc of ``turn_radius`` [m] tangent to both legs (see the module text).

    Arc length gamma = sum of the pieces: legs shortened by the tangent lengths at their
    ends, plus R |turn| per corner. Collinear corners (turn 0) and legs used up entirely
    by their corners' arcs add no segment, so every joint stays G1.
    """
    pts = [tuple(map(float, p)) for p in points]
    headings, turns, tangents = waypoint_corners(pts, turn_radius)
    segments: list[Segment] = []
    for k, th in enumerate(headings):
        tx, ty = math.cos(th), math.sin(th)
        start = tangents[k]
        length = math.dist(pts[k], pts[k + 1]) - tangents[k] - tangents[k + 1]
        if length > _FIT_SLACK_M:
            segments.append(Line(pts[k][0] + start * tx, pts[k][1] + start * ty, th, length))
        turn = turns[k + 1]
        if k + 1 < len(headings) and turn != 0.0:
            t_in = tangents[k + 1]   # the arc starts T before the corner, on the incoming leg
            x, y = pts[k + 1]
            segments.append(Arc(x - t_in * tx, y - t_in * ty, th, turn_radius, turn))
    return CompositePath(segments)


def circle_path(radius: float, laps: float = 1.0, first_turn: int = 1, x0: float = 0.0,
                y0: float = 0.0, heading: float = 0.0) -> CompositePath:
    """Circle of ``radius`` [m] from (x0, y0) heading ``heading`` [rad from North], for
    ``laps`` laps (fractions allowed); ``first_turn`` = +1 turns toward n (clockwise seen
    from above, North up, East right), -1 away. Its centre is at p0 + first_turn R n0."""
    if not (radius > 0 and laps > 0 and first_turn in (1, -1)):
        raise ValueError("circle needs radius > 0, laps > 0, first_turn = +1 or -1")
    return CompositePath([Arc(x0, y0, heading, radius, first_turn * 2.0 * math.pi * laps)])


def shape(kind: str, *, origin=(0.0, 0.0), heading: float = 0.0, leg_length: float = 150.0,
          turn_radius: float = 30.0, legs: int = 3, first_turn: int = 1, waypoints=None,
          laps: float = 1.0) -> CompositePath:
    """The centre path of a ``[path]`` table (``heading`` in rad). Waypoints are absolute
    NED coordinates: ``origin``, ``heading``, ``leg_length`` and ``legs`` do not apply."""
    x0, y0 = origin
    if kind == "line":
        return CompositePath([Line(x0, y0, heading, leg_length)])
    if kind == "lawnmower":
        return lawnmower(leg_length, turn_radius, legs, first_turn, x0, y0, heading)
    if kind == "waypoints":
        return waypoint_path(waypoints or [], turn_radius)
    if kind == "circle":
        return circle_path(turn_radius, laps, first_turn, x0, y0, heading)
    raise ValueError(f"unknown path type {kind!r}")


def lane_fold(centre: CompositePath, offset: float):
    """The first arc of ``centre`` on whose inside the lane at ``offset`` folds back, as
    (gamma at the arc's start [m], arc), or None. A lane on the side an arc turns toward
    (offset * kappa > 0) has radius R - |offset|: it degenerates when |offset| >= R, i.e.
    when 1 - offset * kappa (the lane's speed factor, paths.LanePath) is <= 0."""
    for start, seg in centre.pieces():
        if isinstance(seg, Arc) and offset * seg.kappa >= 1.0:
            return start, seg
    return None

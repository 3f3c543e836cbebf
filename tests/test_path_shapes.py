"""autopilot.core.path_shapes: waypoint routes and circles (geometry, G1 joints, curvature
sign, arc length), their validation, and the lane check against every turn."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.core.path_shapes import (MAX_TURN_DEG, circle_path, lane_fold, waypoint_corners,
                                        waypoint_path)
from autopilot.core.paths import Arc, LanePath, lawnmower

H = 1e-5
SQUARE = [[0.0, 0.0], [150.0, 0.0], [150.0, 150.0], [0.0, 150.0]]


@st.composite
def routes(draw):
    """A valid route by construction: turns below MAX_TURN_DEG, every leg at least as
    long as the tangent lengths of its two corners (sometimes exactly: arcs that meet)."""
    r = draw(st.floats(1.0, 60.0))
    n = draw(st.integers(2, 7))
    turns = [0.0] + [math.radians(draw(st.floats(-170.0, 170.0))) for _ in range(n - 2)] + [0.0]
    tangent = [r * math.tan(abs(t) / 2) for t in turns]
    th = draw(st.floats(-math.pi, math.pi))
    pts = [(draw(st.floats(-500.0, 500.0)), draw(st.floats(-500.0, 500.0)))]
    for k in range(n - 1):
        th += turns[k]
        extra = draw(st.one_of(st.just(0.0), st.floats(1e-3, 300.0)))
        leg = tangent[k] + tangent[k + 1] + extra
        leg = leg if leg >= 1.0 else leg + 1.0     # a leg always has a direction
        x, y = pts[-1]
        pts.append((x + leg * math.cos(th), y + leg * math.sin(th)))
    return pts, r, turns


def joints(path):
    return [s for s, _ in path.pieces()][1:]


def samples(path, n=41):
    return [path.length * (k + 0.5) / n for k in range(n)]


def check_geometry(path):
    """|t| = 1, t = dp/dgamma, kappa = d heading / d gamma, G1 at every joint."""
    cuts = [0.0] + joints(path) + [path.length]
    for g in samples(path):
        x, y, tx, ty, k = path.at(g)
        assert math.hypot(tx, ty) == pytest.approx(1.0, abs=1e-12)
        if min(abs(g - c) for c in cuts) < 10 * H:
            continue
        (xp, yp, txp, typ, _), (xm, ym, txm, tym, _) = path.at(g + H), path.at(g - H)
        assert ((xp - xm) / (2 * H), (yp - ym) / (2 * H)) == pytest.approx((tx, ty), abs=1e-6)
        # d t / d gamma = kappa n, n = (-ty, tx): kappa > 0 turns toward n
        dtx, dty = (txp - txm) / (2 * H), (typ - tym) / (2 * H)
        assert (dtx, dty) == pytest.approx((k * -ty, k * tx), abs=1e-6)
    for j in joints(path):
        a, b = path.at(j - 1e-9), path.at(j + 1e-9)
        assert a[:4] == pytest.approx(b[:4], abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(routes())
def test_random_routes_are_g1_with_right_tangent_curvature_and_length(route):
    pts, r, turns = route
    path = waypoint_path(pts, r)
    check_geometry(path)
    # ends on the end waypoints, heading along the first and last legs
    assert path.at(0.0)[:2] == pytest.approx(pts[0], abs=1e-9)
    assert path.at(path.length)[:2] == pytest.approx(pts[-1], abs=1e-6)
    # arc length = legs minus the two tangent lengths per corner plus R |turn| per corner
    legs = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
    expect = legs + sum(r * abs(t) - 2 * r * math.tan(abs(t) / 2) for t in turns)
    assert path.length == pytest.approx(expect, rel=1e-9, abs=1e-9)
    assert path.length == pytest.approx(sum(s.length for s in path.segments), rel=1e-12)
    # one arc per turning corner, its curvature sign = the turn's (> 0: toward n)
    arcs = [s for s in path.segments if isinstance(s, Arc)]
    assert [math.copysign(1, a.kappa) for a in arcs] == \
        [math.copysign(1, t) for t in turns[1:-1] if abs(t) > 1e-9]
    assert all(abs(a.kappa) == pytest.approx(1 / r) for a in arcs)


@settings(max_examples=30, deadline=None)
@given(routes(), st.floats(-0.95, 0.95))
def test_lanes_of_random_routes_keep_their_offset(route, frac):
    pts, r, _ = route
    path, d = waypoint_path(pts, r), frac * r      # |d| < R: valid on every turn
    assert lane_fold(path, d) is None
    lane = LanePath(path, d)
    for g in samples(path, 23):
        x, y, dx, dy = lane.point_and_derivative(g)
        cx, cy, tx, ty, k = path.at(g)
        assert math.hypot(x - cx, y - cy) == pytest.approx(abs(d), abs=1e-9)
        assert (x - cx) * -ty + (y - cy) * tx == pytest.approx(d, abs=1e-9)   # on n's side if d > 0
        assert 1 - d * k > 0                     # the lane never runs backwards
        assert math.hypot(dx, dy) == pytest.approx(1 - d * k, abs=1e-12)


@pytest.mark.parametrize("turn_deg", [30.0, 90.0, -90.0, 150.0])
def test_path_passes_inside_the_inner_waypoint_at_the_predicted_distance(turn_deg):
    r, turn = 20.0, math.radians(turn_deg)
    corner = (100.0, 0.0)
    pts = [(0.0, 0.0), corner, (100.0 + 100 * math.cos(turn), 100 * math.sin(turn))]
    path = waypoint_path(pts, r)
    near = min(math.dist(path.at(path.length * k / 20000)[:2], corner) for k in range(20001))
    assert near == pytest.approx(r * (1 / math.cos(turn / 2) - 1), abs=1e-3)
    # on the inside: the arc's midpoint is off the corner toward the side the route turns
    # to, i.e. along +n of the incoming (northbound) leg, East, for a turn > 0
    arc = next(s for s in path.segments if isinstance(s, Arc))
    mid = arc.at(arc.length / 2)
    assert (mid[1] - corner[1]) * math.copysign(1.0, turn) > 0


def test_square_survey():
    path = waypoint_path(SQUARE, 30.0)
    assert len(path.segments) == 5                 # leg, arc, leg, arc, leg
    assert path.length == pytest.approx(3 * 150 - 4 * 30 + 2 * 30 * math.pi / 2)
    # North, then East, then South; both corners turn to starboard (toward n, kappa > 0)
    assert [round(math.degrees(math.atan2(ty, tx))) for _, _, tx, ty, _ in
            (path.at(g) for g in (10.0, 200.0, path.length - 10.0))] == [0, 90, 180]
    assert all(s.kappa == pytest.approx(1 / 30) for s in path.segments if isinstance(s, Arc))
    check_geometry(path)


def test_collinear_waypoints_add_no_arc():
    path = waypoint_path([[0, 0], [50, 0], [120, 0]], 30.0)
    assert all(not isinstance(s, Arc) for s in path.segments)
    assert path.length == pytest.approx(120.0)


@pytest.mark.parametrize("laps, side", [(1.0, 1), (2.0, -1), (0.75, 1)])
def test_circle(laps, side):
    r, x0, y0, th0 = 25.0, 3.0, -4.0, 0.6
    path = circle_path(r, laps, side, x0, y0, th0)
    assert path.length == pytest.approx(2 * math.pi * r * laps)
    check_geometry(path)
    # centre at p0 + side R n0; every point at R from it; kappa = side / R
    cx, cy = x0 - side * r * math.sin(th0), y0 + side * r * math.cos(th0)
    for g in samples(path):
        x, y, _, _, k = path.at(g)
        assert math.hypot(x - cx, y - cy) == pytest.approx(r, abs=1e-9)
        assert k == pytest.approx(side / r)
        for d in (-0.8 * r, 0.5 * r):                  # lanes are concentric circles
            lx, ly, _, _ = LanePath(path, d).point_and_derivative(g)
            assert math.hypot(lx - cx, ly - cy) == pytest.approx(r - side * d, abs=1e-9)
    if laps == int(laps):
        assert path.at(path.length)[:4] == pytest.approx(path.at(0.0)[:4], abs=1e-9)


def test_lane_fold_only_on_the_inside_of_a_turn():
    square = waypoint_path(SQUARE, 30.0)               # two starboard turns (kappa > 0)
    assert lane_fold(square, 30.0)[0] == pytest.approx(120.0)   # the first arc starts there
    assert lane_fold(square, 29.99) is None and lane_fold(square, -300.0) is None
    assert lane_fold(circle_path(30.0, 1.0, -1), -30.0) is not None
    assert lane_fold(circle_path(30.0, 1.0, -1), 30.0) is None
    lm = lawnmower(150.0, 30.0, 3)                     # turns both ways: both sides fold
    assert lane_fold(lm, 30.0) is not None and lane_fold(lm, -30.0) is not None
    assert lane_fold(lm, 29.0) is None and lane_fold(lm, -29.0) is None


@pytest.mark.parametrize("points, radius, words", [
    ([[0, 0]], 30.0, ["has 1 waypoint", "at least 2"]),
    ([[0, 0], [0, 0]], 30.0, ["waypoints_m[1]", "equals waypoints_m[0]", "must differ"]),
    ([[0, 0], [50, 0], [50, 0], [0, 9]], 30.0, ["waypoints_m[2]", "[50, 0]"]),
    ([[0, 0], [100, 0], [0, 1]], 1.0, ["waypoints_m[1]", "[100, 0]", "turns 179.4 deg",
                                       f"less than {MAX_TURN_DEG:g} deg"]),
    ([[0, 0], [100, 0], [100, 40], [0, 40]], 30.0,
     ["waypoints_m[1]", "waypoints_m[2]", "40.00 m long", "need 60.00 m", "turn_radius_m <= 20.00"]),
    ([[0, 0], [20, 0], [20, 100]], 30.0, ["waypoints_m[0]", "waypoints_m[1]", "20.00 m long"]),
    ([[0, 0], [math.nan, 1]], 30.0, ["waypoints_m[1]", "finite"]),
])
def test_invalid_routes_name_the_waypoint(points, radius, words):
    with pytest.raises(ValueError) as exc:
        waypoint_corners(points, radius)
    for w in words:
        assert w in str(exc.value)
    with pytest.raises(ValueError):
        waypoint_path(points, radius)


def test_circle_rejects_bad_arguments():
    for args in ((0.0, 1.0, 1), (10.0, 0.0, 1), (10.0, 1.0, 0)):
        with pytest.raises(ValueError):
            circle_path(*args)

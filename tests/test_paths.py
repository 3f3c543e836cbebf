"""autopilot.core.paths: geometry of lines, arcs, lawn-mowers and offset lanes."""
import math

import pytest

from autopilot.core.paths import Arc, CompositePath, ConstantSpeed, LanePath, Line, lawnmower

H = 1e-5
LM = lawnmower(150.0, 30.0, 3)                    # the paper's centre lane
LM_R = lawnmower(150.0, 30.0, 3, first_turn=-1)
SHAPES = {
    "line": CompositePath([Line(1.0, 2.0, 0.7, 40.0)]),
    "arc+": CompositePath([Arc(0.0, 0.0, 0.3, 12.0, 1.5)]),
    "arc-": CompositePath([Arc(5.0, -1.0, -1.0, 8.0, -2.5)]),
    "lawnmower": LM,
    "lawnmower-right": LM_R,
    "rotated": lawnmower(50.0, 10.0, 4, first_turn=-1, x0=3.0, y0=-7.0, heading=1.2),
}


def interior(path, n=37):
    """Sample points away from segment joints (finite differences need smoothness)."""
    joints = list(path._starts) + [path.length]
    out = []
    for k in range(n):
        g = path.length * (k + 0.5) / n
        if min(abs(g - j) for j in joints) > 1e-3:
            out.append(g)
    return out


def heading(tx, ty):
    return math.atan2(ty, tx)


@pytest.mark.parametrize("name", SHAPES)
def test_tangent_is_unit_and_derivative_of_position(name):
    path = SHAPES[name]
    for g in interior(path):
        x, y, tx, ty, _ = path.at(g)
        assert math.hypot(tx, ty) == pytest.approx(1.0, abs=1e-12)
        xp, yp = path.at(g + H)[:2]
        xm, ym = path.at(g - H)[:2]
        assert (xp - xm) / (2 * H) == pytest.approx(tx, abs=1e-6)
        assert (yp - ym) / (2 * H) == pytest.approx(ty, abs=1e-6)


@pytest.mark.parametrize("name", SHAPES)
def test_curvature_is_heading_rate(name):
    path = SHAPES[name]
    for g in interior(path):
        k = path.curvature(g)
        dth = heading(*path.at(g + H)[2:4]) - heading(*path.at(g - H)[2:4])
        dth = (dth + math.pi) % (2 * math.pi) - math.pi
        assert dth / (2 * H) == pytest.approx(k, abs=1e-6)


@pytest.mark.parametrize("name", SHAPES)
def test_continuity_at_joints(name):
    path = SHAPES[name]
    for j in path._starts[1:]:
        a, b = path.at(j - 1e-9), path.at(j + 1e-9)
        assert a[:4] == pytest.approx(b[:4], abs=1e-7)


def test_lawnmower_length_and_corners():
    assert LM.length == pytest.approx(450.0 + 2 * math.pi * 30.0)
    assert len(LM.segments) == 5
    # North leg, turn toward East (the normal), South leg, turn back, North leg
    corners = [(0.0, (0.0, 0.0), 0.0), (150.0, (150.0, 0.0), 0.0),
               (150.0 + 30 * math.pi, (150.0, 60.0), math.pi),
               (300.0 + 30 * math.pi, (0.0, 60.0), math.pi),
               (300.0 + 60 * math.pi, (0.0, 120.0), 0.0), (LM.length, (150.0, 120.0), 0.0)]
    for g, (x, y), th in corners:
        p = LM.at(g)
        assert p[:2] == pytest.approx((x, y), abs=1e-9)
        assert p[2:4] == pytest.approx((math.cos(th), math.sin(th)), abs=1e-9)
    assert LM.curvature(150.0 + 15 * math.pi) == pytest.approx(1 / 30)
    assert LM.curvature(300.0 + 45 * math.pi) == pytest.approx(-1 / 30)
    assert LM_R.at(150.0 + 30 * math.pi)[:2] == pytest.approx((150.0, -60.0), abs=1e-9)


def test_normal_is_starboard():
    # n = (-ty, tx): heading North -> n points East; kappa > 0 turns toward n
    x, y, tx, ty, k = LM.at(150.0 + 1.0)
    assert k > 0 and ty > 0


@pytest.mark.parametrize("args", [(150, 30, 0), (0, 30, 3), (150, -1, 3), (150, 30, 3, 0)])
def test_lawnmower_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        lawnmower(*args)


def test_empty_path_rejected():
    with pytest.raises(ValueError):
        CompositePath([])


@pytest.mark.parametrize("over", [0.5, 10.0, 200.0])
def test_straight_extension_beyond_both_ends(over):
    x0, y0, tx0, ty0, _ = LM.at(0.0)
    p = LM.at(-over)
    assert p == pytest.approx((x0 - over * tx0, y0 - over * ty0, tx0, ty0, 0.0))
    xe, ye, txe, tye, _ = LM.at(LM.length)
    q = LM.at(LM.length + over)
    assert q == pytest.approx((xe + over * txe, ye + over * tye, txe, tye, 0.0))


@pytest.mark.parametrize("d", [0.0, 10.0, -10.0, 25.0])
@pytest.mark.parametrize("path", [LM, LM_R], ids=["left", "right"])
def test_lane_derivative_matches_finite_differences(path, d):
    lane = LanePath(path, d)
    for g in interior(path) + [-5.0, path.length + 5.0]:
        x, y, dx, dy = lane.point_and_derivative(g)
        xp, yp = lane.point_and_derivative(g + H)[:2]
        xm, ym = lane.point_and_derivative(g - H)[:2]
        assert ((xp - xm) / (2 * H), (yp - ym) / (2 * H)) == pytest.approx((dx, dy), abs=1e-6)
        cx, cy, tx, ty, k = path.at(g)
        assert (dx, dy) == pytest.approx((tx * (1 - d * k), ty * (1 - d * k)), abs=1e-12)
        assert math.hypot(x - cx, y - cy) == pytest.approx(abs(d), abs=1e-9)
        # the offset is perpendicular to the tangent, on the side of n for d > 0
        assert (x - cx) * tx + (y - cy) * ty == pytest.approx(0.0, abs=1e-9)
        assert (x - cx) * -ty + (y - cy) * tx == pytest.approx(d, abs=1e-9)


@pytest.mark.parametrize("d, speed", [(0.0, 1.0), (-10.0, 1 + 10 / 30), (10.0, 1 - 10 / 30)])
def test_lane_speed_on_first_turn(d, speed):
    lane = LanePath(LM, d)
    for g in (151.0, 150.0 + 15 * math.pi, 149.0 + 30 * math.pi):
        _, _, dx, dy = lane.point_and_derivative(g)
        assert math.hypot(dx, dy) == pytest.approx(speed)
    # on the straight legs every lane moves at the centre speed
    assert math.hypot(*lane.point_and_derivative(75.0)[2:]) == pytest.approx(1.0)


def test_second_turn_swaps_inner_and_outer():
    g = 300.0 + 45 * math.pi
    assert math.hypot(*LanePath(LM, 10.0).point_and_derivative(g)[2:]) == pytest.approx(4 / 3)
    assert math.hypot(*LanePath(LM, -10.0).point_and_derivative(g)[2:]) == pytest.approx(2 / 3)


def test_lane_sample_and_abreast():
    lanes = [LanePath(LM, d) for d in (0.0, 10.0, -10.0)]
    pts = [c for ln in lanes for c in ln.sample([75.0])[0]]
    assert pts == pytest.approx([75.0, 0.0, 75.0, 10.0, 75.0, -10.0])


def test_constant_speed_profile():
    sp = ConstantSpeed(1.25)
    assert [sp.speed(g) for g in (-3.0, 0.0, 500.0)] == [1.25] * 3
    assert sp.dspeed_dgamma(12.0) == 0.0 and sp.lipschitz == 0.0


@pytest.mark.parametrize("d", [-8.0, 0.0, 8.0])
@pytest.mark.parametrize("gamma", [0.0, 12.3, 75.0, 149.0, 190.0, 260.0, 330.0, 500.0])
def test_nearest_gamma_recovers_a_point_near_the_lane(d, gamma):
    """A vehicle 0.3 m off its lane is put back at its own gamma (to the search's
    resolution), also on a lawn-mower's turns, given a window around it."""
    lane = LanePath(LM, d)
    x, y, dx, dy = lane.point_and_derivative(gamma)
    got = lane.nearest_gamma(x + 0.3 * -dy, y + 0.3 * dx, gamma - 60.0, gamma + 60.0)
    assert got == pytest.approx(gamma, abs=0.3)


def test_nearest_gamma_keeps_to_its_window():
    """Between legs 1 and 2 of the lawn-mower (60 m apart), nearer leg 2: the whole lane's
    nearest point is on leg 2, a window on leg 1 keeps it there; a reversed or empty
    window is no error."""
    lane = LanePath(LM, 0.0)
    x1, y1, _, _ = lane.point_and_derivative(100.0)            # leg 1
    x2, y2, _, _ = lane.point_and_derivative(LM.length / 2)    # leg 2
    mid_x, mid_y = x1, (y1 + y2) / 2 + 1.0
    assert lane.nearest_gamma(mid_x, mid_y, 0.0, LM.length) > 150.0
    assert lane.nearest_gamma(mid_x, mid_y, 60.0, 140.0) == pytest.approx(100.0, abs=0.3)
    assert lane.nearest_gamma(mid_x, mid_y, 140.0, 60.0) == pytest.approx(100.0, abs=0.3)
    assert lane.nearest_gamma(mid_x, mid_y, 50.0, 50.0) == 50.0

"""Spatial paths p_d(gamma) with analytic tangent and curvature (paper Sec. 2.2).

gamma is arc length along the path [m]. A point of a path is returned as the tuple
``(x, y, tx, ty, kappa)``: position [m], unit tangent, and signed curvature [1/m].
Frames: local NED, x North, y East. The normal is n = (-ty, tx), the tangent turned
+90 deg about the down axis (to starboard: from North toward East). kappa > 0 turns
toward n, i.e. d t/d gamma = kappa n and d n/d gamma = -kappa t.

Beyond its ends a path continues along its end tangents (straight, kappa = 0), so
a virtual target that backs up before gamma = 0 or runs past the end stays defined.
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

PathPoint = tuple[float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class Line:
    """Straight segment from (x0, y0) along ``heading`` [rad from North] for ``length`` m."""

    x0: float
    y0: float
    heading: float
    length: float

    def at(self, s: float) -> PathPoint:
        tx, ty = math.cos(self.heading), math.sin(self.heading)
        return self.x0 + s * tx, self.y0 + s * ty, tx, ty, 0.0

    def end(self) -> tuple[float, float, float]:
        x, y, _, _, _ = self.at(self.length)
        return x, y, self.heading


@dataclass(frozen=True, slots=True)
class Arc:
    """Circular arc from (x0, y0), initial heading, radius [m], signed sweep [rad].

    sweep > 0 turns toward the normal n (kappa = +1/radius), sweep < 0 away from it.
    """

    x0: float
    y0: float
    heading: float
    radius: float
    sweep: float

    @property
    def length(self) -> float:
        return abs(self.sweep) * self.radius

    @property
    def kappa(self) -> float:
        return math.copysign(1.0 / self.radius, self.sweep)

    def at(self, s: float) -> PathPoint:
        k = self.kappa
        th = self.heading + k * s
        tx, ty = math.cos(th), math.sin(th)
        # p(s) = p0 + (1/kappa) [sin th - sin th0, cos th0 - cos th]
        x = self.x0 + (ty - math.sin(self.heading)) / k
        y = self.y0 + (math.cos(self.heading) - tx) / k
        return x, y, tx, ty, k

    def end(self) -> tuple[float, float, float]:
        x, y, _, _, _ = self.at(self.length)
        return x, y, self.heading + self.sweep


Segment = Line | Arc


class CompositePath:
    """Segments joined end to start; gamma is the arc length from the first start."""

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise ValueError("a path needs at least one segment")
        self.segments = tuple(segments)
        starts, total = [], 0.0
        for seg in self.segments:
            starts.append(total)
            total += seg.length
        self._starts = starts
        self.length = total

    def at(self, gamma: float) -> PathPoint:
        """Point, unit tangent and curvature at gamma (straight extension past the ends)."""
        if gamma < 0.0:
            x, y, tx, ty, _ = self.segments[0].at(0.0)
            return x + gamma * tx, y + gamma * ty, tx, ty, 0.0
        if gamma > self.length:
            last = self.segments[-1]
            x, y, tx, ty, _ = last.at(last.length)
            over = gamma - self.length
            return x + over * tx, y + over * ty, tx, ty, 0.0
        i = bisect_right(self._starts, gamma) - 1
        return self.segments[i].at(gamma - self._starts[i])

    def curvature(self, gamma: float) -> float:
        return self.at(gamma)[4]

    def pieces(self) -> list[tuple[float, Segment]]:
        """(gamma at the segment's start, segment) for every segment, in order."""
        return list(zip(self._starts, self.segments))


class LanePath:
    """Lane of a centre path offset by ``offset`` m along its normal (formations).

    p_di(gamma) = p_c(gamma) + d_i n(gamma);  dp_di/dgamma = t(gamma) (1 - d_i kappa(gamma)).
    gamma stays the centre-lane arc length, so vehicles at equal gamma are abreast.
    """

    def __init__(self, centre: CompositePath, offset: float):
        self.centre = centre
        self.offset = offset

    def point_and_derivative(self, gamma: float) -> tuple[float, float, float, float]:
        """(x, y, dx/dgamma, dy/dgamma) of the lane at centre-lane parameter gamma."""
        x, y, tx, ty, k = self.centre.at(gamma)
        d = self.offset
        scale = 1.0 - d * k
        return x - d * ty, y + d * tx, tx * scale, ty * scale

    def sample(self, gammas) -> list[tuple[float, float]]:
        return [self.point_and_derivative(g)[:2] for g in gammas]

    def nearest_gamma(self, x: float, y: float, lo: float, hi: float, step_m: float = 0.5) -> float:
        """The gamma in [lo, hi] of the lane point nearest (x, y) [m], to a tenth of
        ``step_m`` (sampled, then refined around the best sample). The window is the
        caller's prior on where the target can be: a lawn-mower's legs pass near each
        other, so the nearest point of the whole lane may be on another leg. Used where
        a target must be put back where its vehicle is (an autopilot restarted mid-run)."""
        lo, hi = max(0.0, min(lo, hi)), min(self.centre.length, max(lo, hi))
        if hi <= lo:
            return lo

        def d2(g: float) -> float:
            px, py, _, _ = self.point_and_derivative(g)
            return (px - x) ** 2 + (py - y) ** 2
        n = max(2, int((hi - lo) / step_m) + 1)
        g0 = min((lo + (hi - lo) * i / (n - 1) for i in range(n)), key=d2)
        fine = step_m / 10.0
        return min((min(hi, max(lo, g0 + fine * j)) for j in range(-10, 11)), key=d2)


def lawnmower(leg_length: float, turn_radius: float, legs: int, first_turn: int = 1,
              x0: float = 0.0, y0: float = 0.0, heading: float = 0.0) -> CompositePath:
    """Lawn-mower survey: ``legs`` straight legs joined by semicircles of alternating side.

    ``first_turn`` = +1 turns the first semicircle toward the normal (East when the
    first leg heads North), -1 away from it.
    """
    if legs < 1 or leg_length <= 0 or turn_radius <= 0 or first_turn not in (1, -1):
        raise ValueError("lawnmower needs legs >= 1, positive lengths, first_turn = +1 or -1")
    segments: list[Segment] = []
    x, y, th, side = x0, y0, heading, first_turn
    for leg in range(legs):
        line = Line(x, y, th, leg_length)
        segments.append(line)
        x, y, th = line.end()
        if leg < legs - 1:
            arc = Arc(x, y, th, turn_radius, side * math.pi)
            segments.append(arc)
            x, y, th = arc.end()
            side = -side
    return CompositePath(segments)


@dataclass(frozen=True, slots=True)
class ConstantSpeed:
    """Desired speed profile v_bar_d(gamma) = v [m/s]; Lipschitz constant kappa = 0."""

    v: float

    def speed(self, gamma: float) -> float:
        return self.v

    def dspeed_dgamma(self, gamma: float) -> float:
        return 0.0

    lipschitz = 0.0

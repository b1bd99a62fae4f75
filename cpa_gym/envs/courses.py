"""The courses of ``CPABicyclePath-v0``: exact geometry, sampled by arc length, and the
compiled search for the nearest point of a course.

Frame of a course: origin at the rear-wheel contact point at reset, x along the heading at
reset, y to its left. Every course is ``COURSE_LENGTH`` (40 m) of path from the origin:

- ``"straight"``: the x axis;
- ``"circle"``: radius 6 m to the left, centre (0, 6);
- ``"lane-change"``: y = 0 for x < 10, y = 2 (10u^3 - 15u^4 + 6u^5) with u = (x - 10) / 20
  for 10 <= x <= 30, y = 2 for x > 30 (continuous in curvature);
- ``"slalom"``: y = 1 - cos(2 pi x / 12) (2 m peak to peak, 12 m wavelength);
- ``"random"``: from the episode's generator, a chain of straight segments and arcs
  (curvature at most 1/4 per m, continuous heading), or one of the named courses.

A course is stored as rows (x, y, heading, curvature) at arc lengths
``-BACK, -BACK + DS, ..., COURSE_LENGTH + AHEAD``: straight extensions before the start and
past the end (along the end tangents) keep the nearest point and the preview defined there.
Points lie exactly on the curve (closed forms in x for the curves given as y(x)); the
nearest point is found on the polyline through them, whose chords deviate from the curve by
at most ``DS^2 kappa / 8`` (1.4e-5 m at the slalom's largest curvature).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

__all__ = [
    "COURSE_NAMES",
    "COURSES",
    "COURSE_LENGTH",
    "DS",
    "BACK",
    "AHEAD",
    "N_POINTS",
    "MAX_RANDOM_CURVATURE",
    "Course",
    "named_course",
    "random_course",
    "make_course",
    "nearest_point",
    "curvature_at",
    "CX",
    "CY",
    "CHEADING",
    "CKAPPA",
]

#: The named courses, in the order of the docs and the evaluation.
COURSE_NAMES = ("straight", "circle", "lane-change", "slalom")
#: What the ``course`` keyword and reset option accept.
COURSES = COURSE_NAMES + ("random",)
#: Length of every course (m of path from the origin).
COURSE_LENGTH = 40.0
#: Arc-length spacing of the stored points (m).
DS = 0.02
#: Straight extensions before the start and past the end (m).
BACK = 5.0
AHEAD = 10.0
N_POINTS = int(round((BACK + COURSE_LENGTH + AHEAD) / DS)) + 1
_S = np.linspace(-BACK, COURSE_LENGTH + AHEAD, N_POINTS)
#: Largest curvature of a random chain's arcs (1/m): a 4 m radius.
MAX_RANDOM_CURVATURE = 0.25
#: Probability that a ``"random"`` course is one of the named ones (each equally likely).
NAMED_SHARE = 0.4
#: Lengths of a random chain's segments (m) and the smallest nonzero |curvature| (1/m).
SEGMENT_LENGTHS = (4.0, 12.0)
MIN_RANDOM_CURVATURE = 1.0 / 40.0
STRAIGHT_SHARE = 0.3

#: Columns of a course's points.
CX, CY, CHEADING, CKAPPA = range(4)

_CIRCLE_RADIUS = 6.0
_SLALOM_K = 2.0 * math.pi / 12.0


@dataclasses.dataclass(frozen=True, eq=False)
class Course:
    """A course: ``name`` and ``points`` (N_POINTS, 4) = (x, y, heading, curvature) at the
    arc lengths ``s`` (the ``-BACK .. COURSE_LENGTH + AHEAD`` grid)."""

    name: str
    points: np.ndarray

    @property
    def s(self) -> np.ndarray:
        """Arc lengths of the points (m)."""
        return _S

    @property
    def length(self) -> float:
        """Length of the course proper (m), without the extensions."""
        return COURSE_LENGTH

    def project(self, x: float, y: float, hint: float = 0.0) -> tuple[float, float, float]:
        """(lateral error, arc length, tangent heading) of the nearest point to (x, y) within
        a window of +-``SEARCH_WINDOW`` m around the arc length ``hint``; lateral error
        positive left of the course (m)."""
        k = int(round((hint + BACK) / DS))
        k = min(max(k, 0), N_POINTS - 2)
        out = np.zeros(3)
        nearest_point(self.points, x, y, k, out)
        return float(out[0]), float(out[1]), float(out[2])


def _extend(s, x, y, th, kap, s0, s1):
    """Straight extensions of a course given on [s0, s1]: before s0 along the start tangent,
    after s1 along the end tangent (curvature 0)."""
    out = np.empty((s.size, 4))
    inside = (s >= s0) & (s <= s1)
    out[inside, CX], out[inside, CY], out[inside, CHEADING], out[inside, CKAPPA] = x, y, th, kap
    i0, i1 = np.flatnonzero(inside)[[0, -1]]
    for sel, i, ref in ((s < s0, i0, s0), (s > s1, i1, s1)):
        d = s[sel] - ref
        out[sel, CX] = out[i, CX] + d * math.cos(out[i, CHEADING])
        out[sel, CY] = out[i, CY] + d * math.sin(out[i, CHEADING])
        out[sel, CHEADING] = out[i, CHEADING]
        out[sel, CKAPPA] = 0.0
    return out


def _graph_course(f, df, d2f, x_max):
    """Points of the curve y = f(x), x >= 0, at the arc lengths of the grid: s(x) by
    Gauss-Legendre quadrature of sqrt(1 + f'^2) on a fine grid, inverted by interpolation;
    positions, heading and curvature from the closed forms at those x."""
    xs = np.linspace(0.0, x_max, int(x_max / 1e-3) + 1)
    g, w = np.polynomial.legendre.leggauss(5)
    a, b = xs[:-1, None], xs[1:, None]
    nodes = 0.5 * (b - a) * g + 0.5 * (a + b)
    seg = (0.5 * (b - a) * np.sqrt(1.0 + df(nodes) ** 2) * w).sum(axis=1)
    s_of_x = np.concatenate([[0.0], np.cumsum(seg)])
    if s_of_x[-1] < COURSE_LENGTH:
        raise AssertionError("x_max too short for the course length")
    s = _S[(_S >= 0.0) & (_S <= COURSE_LENGTH)]
    x = np.interp(s, s_of_x, xs)
    d1, d2 = df(x), d2f(x)
    kap = d2 / (1.0 + d1 * d1) ** 1.5
    return _extend(_S, x, f(x), np.arctan(d1), kap, 0.0, COURSE_LENGTH)


def _lane(x):
    u = np.clip((x - 10.0) / 20.0, 0.0, 1.0)
    return 2.0 * (10 * u**3 - 15 * u**4 + 6 * u**5)


def _dlane(x):
    inside = (x > 10.0) & (x < 30.0)
    u = np.clip((x - 10.0) / 20.0, 0.0, 1.0)
    return np.where(inside, 2.0 * (30 * u**2 - 60 * u**3 + 30 * u**4) / 20.0, 0.0)


def _d2lane(x):
    inside = (x > 10.0) & (x < 30.0)
    u = np.clip((x - 10.0) / 20.0, 0.0, 1.0)
    return np.where(inside, 2.0 * (60 * u - 180 * u**2 + 120 * u**3) / 400.0, 0.0)


def _chain(segments) -> np.ndarray:
    """Points of a chain of (length, curvature) segments from the origin along x, heading
    continuous; exact arcs and lines."""
    s = _S[(_S >= 0.0) & (_S <= COURSE_LENGTH)]
    out = np.empty((s.size, 4))
    x0 = y0 = th0 = s0 = 0.0
    for length, kap in segments:
        sel = (s >= s0) & (s <= s0 + length + 1e-12)
        d = s[sel] - s0
        if kap == 0.0:
            x, y, th = x0 + d * math.cos(th0), y0 + d * math.sin(th0), np.full(d.size, th0)
        else:
            th = th0 + kap * d
            x = x0 + (np.sin(th) - math.sin(th0)) / kap
            y = y0 - (np.cos(th) - math.cos(th0)) / kap
        out[sel] = np.column_stack([x, y, th, np.full(d.size, kap)])
        if kap == 0.0:
            x0, y0 = x0 + length * math.cos(th0), y0 + length * math.sin(th0)
        else:
            th1 = th0 + kap * length
            x0 += (math.sin(th1) - math.sin(th0)) / kap
            y0 -= (math.cos(th1) - math.cos(th0)) / kap
            th0 = th1
        s0 += length
        if s0 >= COURSE_LENGTH:
            break
    return _extend(_S, out[:, CX], out[:, CY], out[:, CHEADING], out[:, CKAPPA], 0.0, COURSE_LENGTH)


def _build(name: str) -> np.ndarray:
    if name == "straight":
        return _chain([(COURSE_LENGTH, 0.0)])
    if name == "circle":
        return _chain([(COURSE_LENGTH, 1.0 / _CIRCLE_RADIUS)])
    if name == "lane-change":
        return _graph_course(_lane, _dlane, _d2lane, 45.0)
    if name == "slalom":
        k = _SLALOM_K
        return _graph_course(
            lambda x: 1.0 - np.cos(k * x),
            lambda x: k * np.sin(k * x),
            lambda x: k * k * np.cos(k * x),
            45.0,
        )
    raise ValueError(f"course must be one of {COURSES}, got {name!r}")


_NAMED: dict[str, Course] = {}


def named_course(name: str) -> Course:
    """The named course ``name`` (one of ``COURSE_NAMES``), built once per process."""
    if not isinstance(name, str):
        raise TypeError(f"course must be a string, one of {COURSES}, got {type(name).__name__}")
    if name not in COURSE_NAMES:
        raise ValueError(f"course must be one of {COURSES}, got {name!r}")
    if name not in _NAMED:
        pts = _build(name)
        pts.setflags(write=False)
        _NAMED[name] = Course(name, pts)
    return _NAMED[name]


def random_course(rng: np.random.Generator) -> Course:
    """A training course from ``rng``: with probability ``NAMED_SHARE`` one of the named
    courses (each equally likely), else a chain (name ``"chain"``) of segments of length
    uniform in ``SEGMENT_LENGTHS``, each straight with probability ``STRAIGHT_SHARE``,
    else an arc of |curvature| log-uniform in [1/40, 1/4] per m and a random sign."""
    if rng.uniform() < NAMED_SHARE:
        return named_course(COURSE_NAMES[int(rng.integers(len(COURSE_NAMES)))])
    segments, total = [], 0.0
    lo, hi = math.log(MIN_RANDOM_CURVATURE), math.log(MAX_RANDOM_CURVATURE)
    while total < COURSE_LENGTH:
        length = float(rng.uniform(*SEGMENT_LENGTHS))
        if rng.uniform() < STRAIGHT_SHARE:
            kap = 0.0
            rng.uniform()  # same draws per segment either way
        else:
            kap = math.exp(rng.uniform(lo, hi)) * (1.0 if rng.uniform() < 0.5 else -1.0)
        segments.append((length, kap))
        total += length
    return Course("chain", _chain(segments))


def make_course(name: str, rng: np.random.Generator | None = None) -> Course:
    """``named_course(name)``, or ``random_course(rng)`` for ``"random"``."""
    if name == "random":
        if rng is None:
            raise ValueError('course "random" needs a generator')
        return random_course(rng)
    return named_course(name)


#: Half-width of the nearest-point search around the previous nearest point (m). A control
#: step moves the bicycle < 0.1 m; the window must stay below the smallest radius of
#: curvature minus the off-course distance so that the search cannot jump across a bend.
SEARCH_WINDOW = 1.0
_W = int(round(SEARCH_WINDOW / DS))


@njit(cache=True)
def nearest_point(points, x, y, k, out):
    """The nearest point of the polyline ``points`` to (x, y) among the segments within
    ``SEARCH_WINDOW`` of segment ``k``: writes (signed lateral error, arc length, tangent
    heading) into ``out`` and returns the index of its segment. Ties go to the earlier
    segment, so the search is deterministic."""
    n = points.shape[0]
    lo = max(0, k - _W)
    hi = min(n - 2, k + _W)
    best = 1e300
    jb = lo
    tb = 0.0
    for j in range(lo, hi + 1):
        ax, ay = points[j, CX], points[j, CY]
        dx, dy = points[j + 1, CX] - ax, points[j + 1, CY] - ay
        qx, qy = x - ax, y - ay
        L2 = dx * dx + dy * dy
        t = (qx * dx + qy * dy) / L2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        ex, ey = qx - t * dx, qy - t * dy
        d2 = ex * ex + ey * ey
        if d2 < best:
            best, jb, tb = d2, j, t
    ax, ay = points[jb, CX], points[jb, CY]
    dx, dy = points[jb + 1, CX] - ax, points[jb + 1, CY] - ay
    cross = dx * (y - ay) - dy * (x - ax)
    out[0] = math.copysign(math.sqrt(best), cross) if best > 0.0 else 0.0
    out[1] = -BACK + (jb + tb) * DS
    out[2] = points[jb, CHEADING] + tb * (points[jb + 1, CHEADING] - points[jb, CHEADING])
    return jb


@njit(cache=True)
def curvature_at(points, s):
    """The course curvature at arc length ``s`` (linear between points; clamped to the
    stored range)."""
    u = (s + BACK) / DS
    n = points.shape[0]
    if u <= 0.0:
        return points[0, CKAPPA]
    if u >= n - 1:
        return points[n - 1, CKAPPA]
    j = int(u)
    f = u - j
    return points[j, CKAPPA] + f * (points[j + 1, CKAPPA] - points[j, CKAPPA])

"""Plane geometry of TPMP: movable areas, NPTN and the bottleneck (paper §4.3, Alg. 2).

A UAV's *movable area* is the intersection of closed disks — one of radius
``r_c`` around each Ẽ-neighbour (Def. 4.1) and one of radius ``r_s`` around
each target it covers (Def. 4.2) — minus the open obstacle disks it must stay
out of (§4.3, last paragraph).

:func:`nearest_point` (the paper's NPTN) returns the point of that area nearest
to a point τ, exactly: the minimum of the distance to τ over a set bounded by
circular arcs is either τ itself, the point of one circle nearest to τ (the
paper's ``I_line``: where the segment from the centre towards τ meets the
circle), or a crossing of two circles (``I_circle``). We enumerate those
candidates, keep the ones inside the area and take the nearest. The circles
through the answer are its *sources*. For a convex area (no obstacles) the
answer is unique; with obstacles ties are broken by the candidate order, which
is deterministic.

Coordinates are local ENU metres as plain ``(x, y)`` float tuples: the sets are
tiny (a UAV has a few neighbours), where Python floats beat numpy arrays.
Membership is tested with a tolerance ``tol`` (default 1e-9 m), so a returned
point is never more than ``tol`` outside any disk.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from planner.errors import InfeasibleError

__all__ = [
    "TOL",
    "Disk",
    "NearestPoint",
    "Point",
    "Source",
    "active_sources",
    "bottleneck",
    "circle_intersections",
    "distance",
    "in_area",
    "movable_area",
    "nearest_point",
]

Point = tuple[float, float]
"""A point in local ENU metres, ``(east, north)``."""

Source = tuple[str, int]
"""What a circle stands for: ``("uav", id)``, ``("target", id)`` or ``("obstacle", index)``."""

TOL = 1e-9
"""Default membership tolerance in metres."""


@dataclass(frozen=True, slots=True)
class Disk:
    """A circle of the movable area: centre, radius and what it stands for.

    For neighbour and target circles the area lies inside; for obstacle circles
    (``source[0] == "obstacle"``) it lies outside.
    """

    x: float
    y: float
    r: float
    source: Source

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x) and math.isfinite(self.y) and math.isfinite(self.r)):
            raise InfeasibleError(f"circle {self.source} has a non-finite centre or radius")
        if self.r < 0:
            raise InfeasibleError(f"circle {self.source} has a negative radius {self.r}")

    @property
    def center(self) -> Point:
        """The centre as a point."""
        return (self.x, self.y)

    @property
    def is_obstacle(self) -> bool:
        """True for a circle the UAV must stay out of."""
        return self.source[0] == "obstacle"


@dataclass(frozen=True, slots=True)
class NearestPoint:
    """The result of NPTN: the point, and the circles whose boundary passes through it."""

    point: Point
    sources: tuple[Source, ...]


def distance(a: Point, b: Point) -> float:
    """Euclidean distance between two points.

    Examples
    --------
    >>> distance((0.0, 0.0), (3.0, 4.0))
    5.0
    """
    return math.hypot(a[0] - b[0], a[1] - b[1])


def in_area(p: Point, disks: Iterable[Disk], *, tol: float = TOL) -> bool:
    """True if ``p`` lies in every inclusion disk and outside every obstacle disk.

    Examples
    --------
    >>> d = Disk(0.0, 0.0, 70.0, ("uav", 1))
    >>> in_area((70.0, 0.0), [d]), in_area((70.1, 0.0), [d])
    (True, False)
    >>> in_area((5.0, 0.0), [])
    True
    """
    for d in disks:
        dist = math.hypot(p[0] - d.x, p[1] - d.y)
        if d.is_obstacle:
            if dist < d.r - tol:
                return False
        elif dist > d.r + tol:
            return False
    return True


def circle_intersections(a: Disk, b: Disk, *, tol: float = TOL) -> list[Point]:
    """Crossing points of two circles' boundaries: zero, one (tangent) or two.

    Coincident centres give no points (equal circles have no isolated crossing,
    and unequal concentric ones none at all).

    Examples
    --------
    >>> circle_intersections(Disk(0.0, 0.0, 1.0, ("uav", 0)), Disk(2.0, 0.0, 1.0, ("uav", 1)))
    [(1.0, 0.0)]
    >>> sorted(circle_intersections(Disk(0, 0, 5, ("uav", 0)), Disk(8, 0, 5, ("uav", 1))))
    [(4.0, -3.0), (4.0, 3.0)]
    >>> circle_intersections(Disk(0, 0, 1, ("uav", 0)), Disk(0, 0, 1, ("uav", 1)))
    []
    """
    dx, dy = b.x - a.x, b.y - a.y
    d = math.hypot(dx, dy)
    if d <= tol:
        return []
    if d > a.r + b.r + tol or d < abs(a.r - b.r) - tol:
        return []
    along = (d * d + a.r * a.r - b.r * b.r) / (2.0 * d)
    h2 = a.r * a.r - along * along
    ux, uy = dx / d, dy / d
    mx, my = a.x + along * ux, a.y + along * uy
    if h2 <= (tol * max(1.0, a.r)) ** 2:
        return [(mx, my)]
    h = math.sqrt(h2)
    return [(mx - h * uy, my + h * ux), (mx + h * uy, my - h * ux)]


def _nearest_on_circle(d: Disk, tau: Point, towards: Point | None) -> Point | None:
    """The point of circle ``d`` nearest to ``tau`` (``I_line``), or None if undefined.

    When ``tau`` is the centre every point is as near; we then take the one in
    the direction of ``towards`` (the UAV's current position), if given.
    """
    vx, vy = tau[0] - d.x, tau[1] - d.y
    n = math.hypot(vx, vy)
    if n <= TOL:
        if towards is None:
            return None
        vx, vy = towards[0] - d.x, towards[1] - d.y
        n = math.hypot(vx, vy)
        if n <= TOL:
            return None
    return (d.x + d.r * vx / n, d.y + d.r * vy / n)


def nearest_point(
    tau: Point,
    disks: Sequence[Disk],
    *,
    current: Point | None = None,
    tol: float = TOL,
) -> NearestPoint | None:
    """NPTN (Alg. 2, lines 1-13): the point of the movable area nearest to ``tau``.

    Parameters
    ----------
    tau : Point
        The point the UAV wants to approach (a new target, or its parent's point).
    disks : sequence of Disk
        Neighbour and covered-target circles (inclusion) and obstacle circles.
    current : Point, optional
        The UAV's current position; only used to break the tie when ``tau`` is
        the centre of an obstacle circle.
    tol : float, keyword-only
        Membership tolerance in metres.

    Returns
    -------
    NearestPoint or None
        The point with its sources (circles whose boundary passes through it
        within ``tol``), or None when the movable area is empty.

    Examples
    --------
    A target inside every circle is returned as it is, with no sources:

    >>> nb = [Disk(0.0, 0.0, 70.0, ("uav", 1)), Disk(50.0, 0.0, 70.0, ("uav", 2))]
    >>> nearest_point((25.0, 10.0), nb)
    NearestPoint(point=(25.0, 10.0), sources=())

    Otherwise the nearest point lies on the boundary, here on one circle:

    >>> r = nearest_point((200.0, 0.0), [Disk(0.0, 0.0, 70.0, ("uav", 1))])
    >>> r.point, r.sources
    ((70.0, 0.0), (('uav', 1),))

    or at a crossing of two circles (both are sources):

    >>> r = nearest_point((25.0, 200.0), nb)
    >>> [round(c, 6) for c in r.point], r.sources
    ([25.0, 65.383484], (('uav', 1), ('uav', 2)))

    Coincident centres and an empty area:

    >>> nearest_point((9.0, 0.0), [Disk(0, 0, 5, ("uav", 1)), Disk(0, 0, 3, ("target", 4))]).point
    (3.0, 0.0)
    >>> nearest_point((0.0, 0.0), [Disk(0, 0, 1, ("uav", 1)), Disk(5, 0, 1, ("uav", 2))]) is None
    True
    """
    if in_area(tau, disks, tol=tol):
        return NearestPoint(tau, ())
    candidates: list[Point] = []
    for d in disks:
        p = _nearest_on_circle(d, tau, current)
        if p is not None:
            candidates.append(p)
    n = len(disks)
    for i in range(n):
        for j in range(i + 1, n):
            candidates.extend(circle_intersections(disks[i], disks[j], tol=tol))
    best: Point | None = None
    best_d = math.inf
    for p in candidates:
        dp = math.hypot(p[0] - tau[0], p[1] - tau[1])
        if dp < best_d - tol and in_area(p, disks, tol=tol):
            best, best_d = p, dp
    if best is None:
        return None
    return NearestPoint(best, active_sources(best, disks, tol=max(tol, 1e-7)))


def active_sources(p: Point, disks: Iterable[Disk], *, tol: float = 1e-7) -> tuple[Source, ...]:
    """The sources of the circles whose boundary passes through ``p`` (within ``tol``)."""
    return tuple(d.source for d in disks if abs(math.hypot(p[0] - d.x, p[1] - d.y) - d.r) <= tol)


_KIND_ORDER = {"uav": 0, "target": 1}


def bottleneck(
    point: Point,
    tau: Point,
    centers: Mapping[Source, Point],
    *,
    exclude: Iterable[Source] = (),
) -> Source | None:
    """The bottleneck (Alg. 2, lines 14-18): the source whose centre makes the largest angle.

    Among the sources of ``point`` (given with their centres), return the one
    minimising ``un(tau - point) · un(centre - point)``, i.e. the circle that
    holds the UAV back most directly. Candidates are UAVs and covered targets
    (an obstacle cannot be asked to move). Ties (within 1e-12) go to a UAV
    before a covered target — asking a neighbour for help can keep a target
    covered, dropping the target cannot — then to the lower id.
    ``exclude`` removes candidates (the UAV's own parent: Theorem 5 says it is
    never the bottleneck, and excluding it guards against rounding).

    Returns None when no candidate is left.

    Examples
    --------
    >>> c = {("uav", 1): (-70.0, 0.0), ("uav", 2): (0.0, 70.0)}
    >>> bottleneck((0.0, 0.0), (100.0, 0.0), c)
    ('uav', 1)
    >>> bottleneck((0.0, 0.0), (100.0, 0.0), c, exclude=[("uav", 1)])
    ('uav', 2)
    >>> bottleneck((0.0, 0.0), (100.0, 0.0), {}) is None
    True
    """
    excluded = set(exclude)
    tx, ty = tau[0] - point[0], tau[1] - point[1]
    tn = math.hypot(tx, ty)
    if tn > 0:
        tx, ty = tx / tn, ty / tn
    best: Source | None = None
    best_key: tuple[float, int, int] | None = None
    for src, c in centers.items():
        if src in excluded:
            continue
        bx, by = c[0] - point[0], c[1] - point[1]
        bn = math.hypot(bx, by)
        cos = (tx * bx + ty * by) / bn if bn > 0 else 0.0
        key = (round(cos, 12), _KIND_ORDER[src[0]], src[1])
        if best_key is None or key < best_key:
            best, best_key = src, key
    return best


def movable_area(disks: Sequence[Disk], *, quad_segs: int = 64) -> object:
    """The movable area as a shapely geometry (polygonal approximation), for plots and checks.

    Returns an empty geometry when there are no inclusion disks to bound it
    (the unconstrained plane is not representable) and no obstacles.

    Examples
    --------
    >>> a = movable_area([Disk(0, 0, 1, ("uav", 1)), Disk(1, 0, 1, ("uav", 2))])
    >>> round(a.area, 2)
    1.23
    >>> movable_area([]).is_empty
    True
    """
    from shapely.geometry import Point as ShapelyPoint
    from shapely.geometry import Polygon

    inclusion = [d for d in disks if not d.is_obstacle]
    if not inclusion:
        return Polygon()
    area = ShapelyPoint(inclusion[0].x, inclusion[0].y).buffer(inclusion[0].r, quad_segs=quad_segs)
    for d in inclusion[1:]:
        area = area.intersection(ShapelyPoint(d.x, d.y).buffer(d.r, quad_segs=quad_segs))
    for d in disks:
        if d.is_obstacle:
            area = area.difference(ShapelyPoint(d.x, d.y).buffer(d.r, quad_segs=quad_segs))
    return area

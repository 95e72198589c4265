"""What one ns-3 run is fed, built without ns-3: waypoints, static tables, traffic (§7.4).

A motion plan arrives as per-UAV breakpoints ``[t, x, y]`` joined by straight
legs at constant speed (what :func:`experiments.online.simulate` records).
That is exactly the semantics of ns-3's ``WaypointMobilityModel``, so the
waypoints are the breakpoints clipped to the simulated window. The static
routing tables are :meth:`planner.Topology.routing_tables`, the tables the
agent computes. Traffic is the paper's: ``K // 3`` random source/destination
pairs (8, 16, 26, 33 for K = 25, 50, 80, 100), re-drawn every 5 s.

Everything here is pure, so the tests check it without the simulator.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from planner import Point

__all__ = [
    "Flow",
    "Route",
    "Waypoint",
    "packets_offered",
    "pair_count",
    "position_at",
    "trace_route",
    "traffic",
    "waypoints",
]

Waypoint = tuple[float, float, float]
"""A breakpoint ``(t_s, x_m, y_m)``."""

Route = tuple[str, list[int]]
"""``("ok" | "cyclic" | "missing", hops visited from the source)``."""


@dataclass(frozen=True, slots=True)
class Flow:
    """One constant-bit-rate UDP flow from ``src`` to ``dst`` over ``[start_s, stop_s)``."""

    src: int
    dst: int
    start_s: float
    stop_s: float

    def __post_init__(self) -> None:
        if self.src == self.dst:
            raise ValueError(f"flow from {self.src} to itself")
        if not self.stop_s > self.start_s >= 0.0:
            raise ValueError(f"flow window [{self.start_s}, {self.stop_s}) is empty or negative")


def pair_count(n_uavs: int) -> int:
    """Communicating pairs at a time: the paper's 8/16/26/33 for K = 25/50/80/100 is ``K // 3``."""
    return max(1, n_uavs // 3) if n_uavs > 1 else 0


def packets_offered(flows: Sequence[Flow], rate_kbps: float, packet_bytes: int) -> int:
    """Packets the CBR sources emit, the base of the loss ratio.

    One per ``8 * packet_bytes / rate`` seconds, the first one interval after
    the start (ns-3's OnOff). Loss counts against this, not against what
    reached IP: with no route, a source's socket refuses the packet before
    FlowMonitor sees it.

    Examples
    --------
    >>> packets_offered([Flow(0, 1, 0.0, 5.0), Flow(1, 0, 5.0, 10.0)], 3.5, 64)
    68
    >>> packets_offered([], 3.5, 64)
    0
    """
    interval = 8.0 * packet_bytes / (rate_kbps * 1e3)
    return sum(int((f.stop_s - f.start_s) / interval + 1e-9) for f in flows)


def traffic(
    ids: Sequence[int],
    n_pairs: int,
    duration_s: float,
    *,
    epoch_s: float = 5.0,
    rng: np.random.Generator,
) -> list[Flow]:
    """Draw ``n_pairs`` distinct ordered pairs per epoch of ``epoch_s``, each a flow for that epoch.

    Examples
    --------
    >>> fl = traffic([0, 1, 2], 2, 10.0, rng=np.random.default_rng(0))
    >>> len(fl), fl[0].start_s, fl[-1].stop_s
    (4, 0.0, 10.0)
    >>> traffic([0], 0, 10.0, rng=np.random.default_rng(0))
    []
    """
    pairs = [(a, b) for a, b in itertools.permutations(ids, 2)]
    if n_pairs > len(pairs):
        raise ValueError(f"{n_pairs} pairs asked of {len(ids)} UAVs")
    flows: list[Flow] = []
    start = 0.0
    while start < duration_s and n_pairs:
        stop = min(start + epoch_s, duration_s)
        for k in rng.choice(len(pairs), size=n_pairs, replace=False):
            flows.append(Flow(pairs[k][0], pairs[k][1], start, stop))
        start = stop
    return flows


def waypoints(trajectory: Sequence[Sequence[float]], duration_s: float) -> list[Waypoint]:
    """Breakpoints of one UAV clipped to ``[0, duration_s]``, strictly increasing in time.

    The first waypoint is at 0 and the last at ``duration_s`` (the UAV holds its
    last position before that), so ns-3 never extrapolates.

    Examples
    --------
    >>> waypoints([[0, 0, 0], [10, 100, 0], [30, 100, 0]], 5.0)
    [(0.0, 0.0, 0.0), (5.0, 50.0, 0.0)]
    >>> waypoints([[0, 1, 2]], 3.0)
    [(0.0, 1.0, 2.0), (3.0, 1.0, 2.0)]
    """
    pts = [(float(t), float(x), float(y)) for t, x, y in trajectory]
    if not pts:
        raise ValueError("empty trajectory")
    out: list[Waypoint] = [(0.0, *position_at(pts, 0.0))]
    out += [p for p in pts if 0.0 < p[0] < duration_s]
    out.append((duration_s, *position_at(pts, duration_s)))
    return [p for i, p in enumerate(out) if i == 0 or p[0] > out[i - 1][0]]


def position_at(points: Sequence[Waypoint], t: float) -> Point:
    """Position at ``t`` on the straight legs between breakpoints; held outside them.

    Examples
    --------
    >>> position_at([(0.0, 0.0, 0.0), (2.0, 4.0, 2.0)], 1.0)
    (2.0, 1.0)
    >>> position_at([(1.0, 3.0, 3.0)], 0.0)
    (3.0, 3.0)
    """
    if t <= points[0][0]:
        return (points[0][1], points[0][2])
    for a, b in itertools.pairwise(points):
        if a[0] <= t <= b[0]:
            s = (t - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 1.0
            return (a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2]))
    return (points[-1][1], points[-1][2])


def trace_route(tables: Mapping[int, Mapping[int, int]], src: int, dst: int) -> Route:
    """Follow next hops from ``src`` to ``dst``: reached, a loop, or a node without an entry.

    Examples
    --------
    >>> trace_route({0: {2: 1}, 1: {2: 2}}, 0, 2)
    ('ok', [0, 1, 2])
    >>> trace_route({0: {2: 1}, 1: {2: 0}}, 0, 2)
    ('cyclic', [0, 1, 0])
    >>> trace_route({0: {2: 1}}, 0, 2)
    ('missing', [0, 1])
    """
    path = [src]
    seen = {src}
    u = src
    while u != dst:
        nxt = tables.get(u, {}).get(dst)
        if nxt is None:
            return "missing", path
        path.append(nxt)
        if nxt in seen:
            return "cyclic", path
        seen.add(nxt)
        u = nxt
    return "ok", path

"""C3RUN, the recovery baseline of §7.5, as the paper enhanced it: one simultaneous move.

Theory of operation
-------------------
The paper says only this of C3RUN [54]: every UAV targets the failed UAV's last
reported position, and the UAVs move (originally one after another, "enhanced
to move simultaneously") to the final positions the original algorithm
computes. Our reading of those final positions: every remaining UAV flies the
straight line towards ``p_last``, all at the same fraction ``s`` of their way
(ULMC), and they stop at the smallest ``s`` that restores connectivity. At
fraction ``s`` a UAV is at ``p_last + (1 - s)(p - p_last)``, so *every*
distance scales by ``1 - s``: nothing connected ever disconnects, the old
forest keeps every edge, and the smallest ``s`` is closed-form.

Two stop criteria (:data:`Criterion`):

* ``"connected"`` (default): the communication graph of the remaining UAVs
  (every pair within ``r_c`` may talk) is connected. It is connected at
  ``r_c`` from ``(1 - s) L <= r_c`` on, where ``L`` is the longest edge of a
  Euclidean minimum spanning tree of the remaining UAVs (the bottleneck).
* ``"relinked"``: the hub links of Ẽ' (the failed UAV's largest-id neighbour to
  every other neighbour, as in TPMP's recovery) are within ``r_c``; this is the
  same new topology TPMP builds, reached by moving everyone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.errors import InfeasibleError
from planner.geometry import Point
from planner.topology import Topology
from planner.ulmc import MotionPlan, ulmc

__all__ = ["C3run", "Criterion", "bottleneck_length", "c3run"]

Criterion = Literal["connected", "relinked"]
"""When C3RUN's UAVs stop: the swarm's disk graph is connected, or Ẽ's hole is re-linked."""


@dataclass(frozen=True, slots=True)
class C3run:
    """C3RUN's final positions, the fraction of the way flown and the single ULMC plan."""

    fraction: float
    positions: dict[int, Point]
    plan: MotionPlan

    @property
    def distance(self) -> float:
        """Cumulative moving distance in metres."""
        return float(
            sum(
                math.hypot(self.plan.dest[u][0] - p[0], self.plan.dest[u][1] - p[1])
                for u, p in self.plan.start.items()
            )
        )

    @property
    def delay(self) -> float:
        """Recovery delay in seconds (the longest leg at the maximum speed)."""
        return self.plan.t_move


def bottleneck_length(points: Mapping[int, Point]) -> float:
    """Longest edge of a Euclidean minimum spanning tree (Prim, O(n²)); 0 for < 2 points.

    The disk graph of ``points`` with range ``r`` is connected iff ``r`` is at
    least this length.

    Examples
    --------
    >>> bottleneck_length({0: (0.0, 0.0), 1: (0.0, 0.0), 2: (3.0, 4.0), 3: (100.0, 4.0)})
    97.0
    >>> bottleneck_length({})
    0.0
    """
    P = np.array(list(points.values()), dtype=float).reshape(-1, 2)
    n = len(P)
    if n < 2:
        return 0.0
    D = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    done = np.zeros(n, dtype=bool)
    done[0] = True
    best = D[0].copy()
    longest = 0.0
    for _ in range(n - 1):
        j = int(np.argmin(np.where(done, np.inf, best)))
        longest = max(longest, float(best[j]))
        done[j] = True
        best = np.minimum(best, D[j])
    return longest


def c3run(
    topology: Topology,
    positions: Mapping[int, Point],
    failed: int,
    *,
    r_c: float,
    v_max: float,
    last: Point | None = None,
    until: Criterion = "connected",
    slack: float = 1e-6,
) -> C3run:
    """C3RUN's recovery after ``failed`` leaves: everyone contracts towards its last position.

    Parameters
    ----------
    topology : Topology
        Ẽ, including ``failed`` (its neighbours matter for ``until="relinked"``).
    positions : mapping of int to Point
        Current positions of the remaining UAVs (and ``failed``'s last one,
        unless ``last`` is given).
    failed : int
        The UAV that left.
    r_c, v_max : float, keyword-only
        Communication range (m) and maximum speed (m/s).
    last : Point, optional, keyword-only
        The failed UAV's last reported position.
    until : {"connected", "relinked"}, keyword-only
        The stop criterion (see the module docstring).
    slack : float, keyword-only
        Stop for ``r_c - slack`` so the result holds at ``r_c`` in floating point.

    Examples
    --------
    Two UAVs 120 m apart either side of the one that failed: both fly 25 m.

    >>> t = Topology([0, 1, 2], [(0, 1), (1, 2)])
    >>> pos = {0: (-60.0, 0.0), 1: (0.0, 0.0), 2: (60.0, 0.0)}
    >>> r = c3run(t, pos, 1, r_c=70.0, v_max=20.0, slack=0.0)
    >>> round(r.fraction, 4), r.positions[2], r.distance, r.delay
    (0.4167, (35.0, 0.0), 50.0, 1.25)
    >>> c3run(t, pos, 0, r_c=70.0, v_max=20.0).fraction  # still connected
    0.0
    """
    rest = [u for u in topology.ids if u != failed]
    neighbors = topology.neighbors(failed)
    try:
        pos = {u: (float(positions[u][0]), float(positions[u][1])) for u in rest}
        src = positions[failed] if last is None else last
    except KeyError as exc:
        raise InfeasibleError(f"no position for UAV {exc.args[0]}") from None
    p_last = (float(src[0]), float(src[1]))
    r = r_c - slack
    if until == "connected":
        length = bottleneck_length(pos)
    elif until == "relinked":
        hub = max(neighbors) if neighbors else None
        length = max(
            (math.dist(pos[o], pos[hub]) for o in neighbors if hub is not None and o != hub),
            default=0.0,
        )
    else:
        raise InfeasibleError(f"unknown C3RUN criterion {until!r}")
    fraction = max(0.0, 1.0 - r / length) if length > 0 else 0.0
    keep = 1.0 - fraction
    final = {
        u: (p_last[0] + keep * (p[0] - p_last[0]), p_last[1] + keep * (p[1] - p_last[1]))
        for u, p in pos.items()
    }
    if fraction == 0.0:
        final = dict(pos)
    return C3run(fraction, final, ulmc(pos, final, v_max=v_max))

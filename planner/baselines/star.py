"""STAR, the formation baseline of §7.3 (item 7): the best coverage a star formation allows.

Theory of operation
-------------------
A star over ``K`` UAVs is a hub and ``K - 1`` leaves, each leaf within ``r_c``
of the hub; the formation is free to sit anywhere. For a hub at ``h`` the
leaves' centres range over the disk ``D(h, r)`` (``r = r_c - slack``), so a
target farther than ``r + r_s`` from ``h`` cannot be covered: that count is an
upper bound for ``h``. We try hubs (every target, every pair midpoint within
``2 r_s``, and a grid over the targets' bounding box) in decreasing order of
that bound, and place the leaves greedily for each: the candidate centres of
:func:`~planner.baselines._cover.candidate_centres`, pulled into ``D(h, r)``,
the one covering the most uncovered targets first. The search stops when no
untried hub's bound beats the best coverage found, so the only gap to the
optimum is the greedy leaf placement (max-coverage greedy, within 1 - 1/e).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from planner.baselines._cover import Deployment, candidate_centres, covered_ids, target_array
from planner.errors import InfeasibleError
from planner.geometry import Point

__all__ = ["star"]


def star(
    targets: Mapping[int, Point],
    n_uavs: int,
    *,
    r_s: float,
    r_c: float,
    grid_m: float = 10.0,
    slack: float = 1e-6,
) -> Deployment:
    """The star deployment covering the most ``targets``: UAV 0 is the hub, 1..K-1 the leaves.

    Examples
    --------
    Two clusters 400 m apart: a star of three reaches only one of them.

    >>> t = {0: (0.0, 0.0), 1: (100.0, 0.0), 2: (500.0, 0.0)}
    >>> d = star(t, 3, r_s=50.0, r_c=70.0)
    >>> sorted(d.covered), max(abs(p[0] - d.positions[0][0]) for p in d.positions.values()) <= 70
    ([0, 1], True)
    >>> star({}, 2, r_s=50.0, r_c=70.0).positions
    {0: (0.0, 0.0), 1: (0.0, 0.0)}
    """
    if n_uavs < 1:
        raise InfeasibleError("a star needs at least one UAV")
    r = r_c - slack
    _, T = target_array(targets)
    if not len(T):
        return Deployment({u: (0.0, 0.0) for u in range(n_uavs)}, frozenset())
    C = candidate_centres(T, r_s)
    lo, hi = T.min(axis=0), T.max(axis=0)
    gx = np.arange(lo[0], hi[0] + grid_m, grid_m)
    gy = np.arange(lo[1], hi[1] + grid_m, grid_m)
    G = np.array(np.meshgrid(gx, gy)).reshape(2, -1).T
    H = np.vstack([C, G])
    reach = np.hypot(H[:, None, 0] - T[None, :, 0], H[:, None, 1] - T[None, :, 1]) <= r + r_s
    bound = reach.sum(axis=1)
    best: tuple[int, list[Point]] = (-1, [])
    for k in np.argsort(-bound, kind="stable"):
        if bound[k] <= best[0]:
            break
        h = H[k]
        V = C - h
        n = np.hypot(V[:, 0], V[:, 1])
        scale = np.minimum(1.0, np.divide(r, n, out=np.ones_like(n), where=n > 0))
        L = h + V * scale[:, None]
        cover = np.hypot(L[:, None, 0] - T[None, :, 0], L[:, None, 1] - T[None, :, 1]) <= r_s
        done = np.hypot(T[:, 0] - h[0], T[:, 1] - h[1]) <= r_s
        placed: list[Point] = [(float(h[0]), float(h[1]))]
        while len(placed) < n_uavs:
            gain = (cover & ~done[None, :]).sum(axis=1)
            j = int(np.argmax(gain))
            if gain[j] == 0:
                break
            placed.append((float(L[j, 0]), float(L[j, 1])))
            done |= cover[j]
        if int(done.sum()) > best[0]:
            best = (int(done.sum()), placed)
    placed = best[1] + [best[1][0]] * (n_uavs - len(best[1]))  # idle leaves sit on the hub
    positions = dict(enumerate(placed))
    return Deployment(positions, covered_ids(positions, targets, r_s))

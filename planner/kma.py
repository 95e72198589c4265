"""KMA, Keep Most Anchors: elect the root UAV for a new target (paper §4.2).

An *anchor* is a UAV that covers at least one existing target. A candidate
root ``u`` is taken not to disturb anchor ``a`` when
``d(τ_new, p_a) <= r_s + r_c · h(u, a)`` (§4.2), ``h`` being the hop count
over Ẽ: the chain between them could stretch that far without moving ``a``.
Every UAV bids its count of disturbed anchors; the lowest bid wins.

Ties are not settled by the paper. We break them by the distance from the
candidate to τ_new (the nearer root moves less and covers sooner), then by the
lower id, so that the election is a total order every UAV evaluates alike
(``docs/interpretations.md``, "KMA ties").

:func:`kma_bid` is one UAV's bid (what the distributed agent computes);
:func:`elect_root` evaluates all bids at once with the hop matrix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from planner.geometry import Point
from planner.topology import Topology

__all__ = ["KmaBid", "anchors", "coverage", "elect_root", "kma_bid", "kma_bids"]


@dataclass(frozen=True, slots=True, order=True)
class KmaBid:
    """One UAV's bid; bids order so that the smallest one wins.

    Attributes
    ----------
    disturbed : int
        Anchors this UAV would disturb as root.
    distance : float
        Its distance to the new target, in metres.
    uav : int
        Its id.
    """

    disturbed: int
    distance: float
    uav: int


def coverage(
    positions: Mapping[int, Point], targets: Mapping[int, Point], r_s: float
) -> dict[int, dict[int, Point]]:
    """For every UAV, the targets within ``r_s`` of it (its η), as ``{target id: point}``.

    Examples
    --------
    >>> coverage({0: (0.0, 0.0), 1: (100.0, 0.0)}, {7: (30.0, 40.0), 8: (500.0, 0.0)}, 50.0)
    {0: {7: (30.0, 40.0)}, 1: {}}
    """
    out: dict[int, dict[int, Point]] = {u: {} for u in positions}
    if not targets or not positions:
        return out
    uids = list(positions)
    tids = list(targets)
    P = np.array([positions[u] for u in uids], dtype=float)
    T = np.array([targets[t] for t in tids], dtype=float)
    D = np.hypot(P[:, None, 0] - T[None, :, 0], P[:, None, 1] - T[None, :, 1])
    for i, j in zip(*np.nonzero(r_s >= D), strict=True):
        out[uids[i]][tids[j]] = targets[tids[j]]
    return out


def anchors(covered: Mapping[int, Mapping[int, Point]]) -> list[int]:
    """The UAVs that cover at least one target, sorted."""
    return sorted(u for u, c in covered.items() if c)


def kma_bid(
    uav: int,
    topology: Topology,
    positions: Mapping[int, Point],
    anchor_ids: list[int],
    tau: Point,
    *,
    r_s: float,
    r_c: float,
) -> KmaBid:
    """The KMA bid of one UAV, from the anchors' positions and its hop counts to them.

    Examples
    --------
    >>> t = Topology([0, 1, 2], [(0, 1), (1, 2)])
    >>> pos = {0: (0.0, 0.0), 1: (60.0, 0.0), 2: (120.0, 0.0)}
    >>> kma_bid(2, t, pos, [0], (300.0, 0.0), r_s=50.0, r_c=70.0)
    KmaBid(disturbed=1, distance=180.0, uav=2)
    """
    p = positions[uav]
    disturbed = 0
    for a in anchor_ids:
        pa = positions[a]
        if math.hypot(tau[0] - pa[0], tau[1] - pa[1]) > r_s + r_c * topology.hops(uav, a):
            disturbed += 1
    return KmaBid(disturbed, math.hypot(tau[0] - p[0], tau[1] - p[1]), uav)


def kma_bids(
    topology: Topology,
    positions: Mapping[int, Point],
    anchor_ids: list[int],
    tau: Point,
    *,
    r_s: float,
    r_c: float,
) -> list[KmaBid]:
    """Every UAV's bid, vectorised over the hop matrix; equal to :func:`kma_bid` for each."""
    ids = topology.ids
    # math.hypot, as in kma_bid, so both give bit-identical bids.
    dist = np.array([math.hypot(tau[0] - positions[u][0], tau[1] - positions[u][1]) for u in ids])
    if anchor_ids:
        cols = np.array([topology.index(a) for a in anchor_ids])
        H = topology.hop_matrix[:, cols]
        counts = (dist[cols][None, :] > r_s + r_c * H).sum(axis=1)
    else:
        counts = np.zeros(len(ids), dtype=np.int64)
    return [KmaBid(int(c), float(d), u) for u, c, d in zip(ids, counts, dist, strict=True)]


def elect_root(
    topology: Topology,
    positions: Mapping[int, Point],
    anchor_ids: list[int],
    tau: Point,
    *,
    r_s: float,
    r_c: float,
) -> int:
    """The KMA winner: fewest disturbed anchors, then nearest to τ, then lowest id.

    Examples
    --------
    >>> t = Topology([0, 1, 2], [(0, 1), (1, 2)])
    >>> pos = {0: (0.0, 0.0), 1: (60.0, 0.0), 2: (120.0, 0.0)}
    >>> elect_root(t, pos, [], (300.0, 0.0), r_s=50.0, r_c=70.0)
    2
    >>> elect_root(t, pos, [2], (-200.0, 0.0), r_s=50.0, r_c=70.0)
    0
    """
    return min(kma_bids(topology, positions, anchor_ids, tau, r_s=r_s, r_c=r_c)).uav

"""STBA, the centralised deployment baseline of §7.3 (item 1): a Steiner tree grown from a sink.

Theory of operation
-------------------
The paper cites STBA [37] as "a deployment algorithm that determines the
positions of a fixed number of UAVs such that the UAV network is globally
connected to a sink node with a fixed location while maximizing the number of
covered targets", and makes the newly appeared target the sink so that it is
covered. We build that deployment as a Steiner tree with relays, grown
greedily from the sink:

1. A UAV sits on the sink (it covers the new target).
2. Candidate sensing centres are the targets and the midpoints of target pairs
   within ``2 r_s``. A candidate's gain is the number of targets it covers
   that nothing covers yet; it slides towards its nearest tree node as far as
   those targets stay within ``r_s``. Joining it then costs ``ceil(d / r)``
   UAVs, ``d`` being the distance left and ``r = r_c - slack``: one on the
   slid centre plus relays spaced evenly on the straight segment (the Steiner
   points).
3. While UAVs remain, add the affordable candidate with the best gain per
   UAV (ties: cheaper, then nearer), with its relays; relays cover what they
   pass over too.
4. UAVs left over (every target covered, or nothing affordable gains) stay
   connected at least cost: each goes to the point nearest its current
   position within ``r`` of the nearest tree node.

Tree nodes are assigned to UAVs by a minimum-cost matching on squared
distances (:func:`scipy.optimize.linear_sum_assignment`), which keeps the
longest flight short. The disk graph of the result is connected at ``r_c`` by
construction, so a spanning tree of it is a valid Ẽ (see
:mod:`planner.baselines.recfg`). STBA itself preserves no topology while it
moves: it relies on dynamic routing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.optimize import linear_sum_assignment

from planner.baselines._cover import Deployment, candidate_centres, covered_ids, target_array
from planner.errors import InfeasibleError
from planner.geometry import Point

__all__ = ["assign", "stba", "stba_nodes"]


def stba_nodes(
    targets: Mapping[int, Point],
    sink: Point,
    n_uavs: int,
    *,
    r_s: float,
    r_c: float,
    slack: float = 1e-6,
) -> list[Point]:
    """The tree nodes of the greedy Steiner construction, the sink first (at most ``n_uavs``).

    Parameters
    ----------
    targets : mapping of int to Point
        The targets to cover (the sink need not be one of them).
    sink : Point
        Where the tree is rooted; a UAV sits on it.
    n_uavs : int
        The budget of UAVs.
    r_s, r_c : float, keyword-only
        Sensing and communication ranges in metres.
    slack : float, keyword-only
        Nodes are spaced at most ``r_c - slack`` apart.

    Examples
    --------
    A target 200 m east of the sink needs the sink UAV, two relays and one on it.

    >>> nodes = stba_nodes({1: (200.0, 0.0)}, (0.0, 0.0), 5, r_s=50.0, r_c=70.0, slack=0.0)
    >>> [(round(x, 1), y) for x, y in nodes]
    [(0.0, 0.0), (50.0, 0.0), (100.0, 0.0), (150.0, 0.0)]

    Nothing to cover, or a single UAV: the sink only.

    >>> stba_nodes({}, (1.0, 2.0), 3, r_s=50.0, r_c=70.0)
    [(1.0, 2.0)]
    """
    if n_uavs < 1:
        raise InfeasibleError("STBA needs at least one UAV for the sink")
    r = r_c - slack
    if not (r > 0 and r_s > 0):
        raise InfeasibleError(f"ranges must be positive (r_c - slack = {r}, r_s = {r_s})")
    _, T = target_array(targets)
    C = candidate_centres(T, r_s)
    cover = np.hypot(C[:, None, 0] - T[None, :, 0], C[:, None, 1] - T[None, :, 1]) <= r_s
    nodes: list[Point] = [(float(sink[0]), float(sink[1]))]
    done = np.hypot(T[:, 0] - sink[0], T[:, 1] - sink[1]) <= r_s
    near = np.hypot(C[:, 0] - sink[0], C[:, 1] - sink[1])  # distance to the tree
    parent = np.zeros(len(C), dtype=np.int64)  # nearest tree node
    while len(nodes) < n_uavs and not done.all():
        budget = n_uavs - len(nodes)
        fresh = cover & ~done[None, :]
        gain = fresh.sum(axis=1)
        # Slide each centre towards its tree node while its fresh targets stay covered.
        Q = np.array(nodes)[parent]
        e = np.divide(Q - C, near[:, None], out=np.zeros_like(C), where=near[:, None] > 0)
        W = T[None, :, :] - C[:, None, :]
        we = np.einsum("ctk,ck->ct", W, e)
        # (1 - 1e-9) r_s: a slid centre must still cover its targets after rounding.
        reach = we + np.sqrt(np.maximum(0.0, we**2 - (W**2).sum(axis=2) + (r_s * (1 - 1e-9)) ** 2))
        pull = np.clip(np.where(fresh, reach, np.inf).min(axis=1, initial=np.inf), 0.0, near)
        cost = np.maximum(1, np.ceil((near - pull) / r - 1e-12)).astype(np.int64)
        ok = (gain > 0) & (cost <= budget)
        if not ok.any():
            break
        ratio = np.where(ok, gain / cost, -1.0)
        best = np.flatnonzero(ratio == ratio.max())
        c = int(min(best, key=lambda k: (cost[k], near[k] - pull[k], k)))
        q = Q[c]
        end = C[c] + pull[c] * e[c]
        for k in range(1, cost[c] + 1):
            p = q + (end - q) * (k / cost[c])
            nodes.append((float(p[0]), float(p[1])))
            done |= np.hypot(T[:, 0] - p[0], T[:, 1] - p[1]) <= r_s
            d = np.hypot(C[:, 0] - p[0], C[:, 1] - p[1])
            closer = d < near
            near = np.where(closer, d, near)
            parent = np.where(closer, len(nodes) - 1, parent)
    return nodes


def assign(positions: Mapping[int, Point], nodes: list[Point], *, r: float) -> dict[int, Point]:
    """Give every node a UAV (least squared flight), and connect the UAVs left over.

    A leftover UAV goes to the point nearest its position within ``r`` of the
    nearest node, so the disk graph stays connected at ``r``.

    Examples
    --------
    >>> assign({0: (0.0, 0.0), 1: (300.0, 0.0)}, [(100.0, 0.0)], r=70.0)
    {0: (100.0, 0.0), 1: (170.0, 0.0)}
    """
    ids = list(positions)
    if len(nodes) > len(ids):
        raise InfeasibleError(f"{len(nodes)} nodes for {len(ids)} UAVs")
    P = np.array([positions[u] for u in ids], dtype=float).reshape(-1, 2)
    N = np.array(nodes, dtype=float).reshape(-1, 2)
    D2 = (P[:, None, 0] - N[None, :, 0]) ** 2 + (P[:, None, 1] - N[None, :, 1]) ** 2
    rows, cols = linear_sum_assignment(D2)
    out: dict[int, Point] = {ids[i]: nodes[j] for i, j in zip(rows, cols, strict=True)}
    for i, u in enumerate(ids):
        if u in out:
            continue
        j = int(np.argmin(D2[i]))
        d = math.sqrt(float(D2[i, j]))
        s = min(1.0, r / d) if d > 0 else 1.0
        q = N[j] + s * (P[i] - N[j])
        out[u] = (float(q[0]), float(q[1]))
    return {u: out[u] for u in ids}


def stba(
    positions: Mapping[int, Point],
    targets: Mapping[int, Point],
    sink: Point,
    *,
    r_s: float,
    r_c: float,
    slack: float = 1e-6,
) -> Deployment:
    """STBA's deployment of the UAVs at ``positions``: the Steiner tree from ``sink``, assigned.

    Examples
    --------
    A target 200 m from the sink takes four UAVs (sink, two relays, one 50 m short of it).

    >>> here = {u: (10.0 * u, 0.0) for u in range(4)}
    >>> d = stba(here, {5: (200.0, 0.0)}, (0.0, 0.0), r_s=50.0, r_c=70.0)
    >>> sorted(d.covered), len(d.positions)
    ([5], 4)
    >>> sorted(stba(dict(list(here.items())[:3]), {5: (200.0, 0.0)}, (0.0, 0.0),
    ...             r_s=50.0, r_c=70.0).covered)
    []
    >>> stba({}, {}, (0.0, 0.0), r_s=50.0, r_c=70.0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: STBA needs at least one UAV for the sink
    """
    nodes = stba_nodes(targets, sink, len(positions), r_s=r_s, r_c=r_c, slack=slack)
    placed = assign(positions, nodes, r=r_c - slack)
    return Deployment(placed, covered_ids(placed, targets, r_s))

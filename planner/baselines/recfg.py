"""TPMP-recfg's topology switch (§7.3 item 2): an STBA deployment and its spanning tree.

Every so often TPMP-recfg asks STBA for a deployment over every appeared
target, takes the minimum spanning tree of that deployment's communication
graph as the new Ẽ', and hands it, with the deployment as target positions, to
the Topology-Reconfiguration mechanism (§5.2): the swarm moves where Ẽ and Ẽ'
both hold, switches, then flies to the deployment under Ẽ'.

The Euclidean minimum spanning tree of the deployment uses no edge longer than
needed to connect it; STBA's disk graph is connected at ``r_c``, so every MST
edge is within ``r_c`` and Ẽ' holds at the deployment.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree

from planner.baselines._cover import Deployment
from planner.baselines.stba import stba
from planner.errors import InfeasibleError
from planner.geometry import Point
from planner.management import Method, Reconfiguration, reconfigure
from planner.topology import Topology

__all__ = ["recfg", "spanning_topology"]


def spanning_topology(positions: Mapping[int, Point], r_c: float) -> Topology:
    """The minimum spanning tree of the points' distances, as a Topology; refused past ``r_c``.

    Examples
    --------
    >>> spanning_topology({0: (0.0, 0.0), 1: (60.0, 0.0), 2: (0.0, 0.0)}, 70.0).edges
    ((0, 1), (0, 2))
    >>> spanning_topology({0: (0.0, 0.0), 1: (80.0, 0.0)}, 70.0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: the deployment is not connected at r_c = 70 m: edge (0, 1) ...
    >>> spanning_topology({}, 70.0).ids
    ()
    """
    ids = list(positions)
    if len(ids) < 2:
        return Topology(ids, [])
    P = np.array([positions[u] for u in ids], dtype=float)
    D = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    # csgraph reads (near) 0 as "no edge"; every spanning tree has n - 1 edges, so adding
    # 1 m to every distance keeps the same minimum tree and keeps coincident pairs.
    tree = minimum_spanning_tree(np.triu(D + 1.0, k=1)).tocoo()
    edges = []
    for i, j in zip(tree.row, tree.col, strict=True):
        if D[i, j] > r_c:
            raise InfeasibleError(
                f"the deployment is not connected at r_c = {r_c:g} m: "
                f"edge ({ids[i]}, {ids[j]}) is {D[i, j]:.3f} m"
            )
        edges.append((ids[i], ids[j]))
    return Topology(ids, edges)


def recfg(
    topology: Topology,
    positions: Mapping[int, Point],
    targets: Mapping[int, Point],
    sink: Point,
    *,
    r_s: float,
    r_c: float,
    v_max: float,
    method: Method = "shrink",
) -> tuple[Deployment, Reconfiguration]:
    """STBA from ``sink`` over ``targets``; reconfigure Ẽ to the deployment's MST; fly there.

    Examples
    --------
    >>> t = Topology([0, 1, 2], [(0, 1), (1, 2)])
    >>> pos = {0: (0.0, 0.0), 1: (60.0, 0.0), 2: (120.0, 0.0)}
    >>> d, r = recfg(t, pos, {7: (0.0, 200.0)}, (0.0, 200.0), r_s=50.0, r_c=70.0, v_max=20.0)
    >>> sorted(d.covered), r.topology == spanning_topology(d.positions, 70.0)
    ([7], True)
    >>> r.positions == d.positions, r.method
    (True, 'switch')
    """
    dep = stba(positions, targets, sink, r_s=r_s, r_c=r_c)
    new = spanning_topology(dep.positions, r_c)
    return dep, reconfigure(
        topology, new, positions, r_c=r_c, v_max=v_max, method=method, targets=dep.positions
    )

"""The communication topology Ẽ: a validated tree over UAV ids (paper §3.2).

A :class:`Topology` is immutable. It is built once from ids and edges, refuses
anything that is not a tree (cycles, disconnection, unknown ids, self-loops,
repeated edges) with a :class:`~planner.errors.TopologyError` naming the
culprit, and then answers the questions TPMP asks of it: neighbours, a BFS
tree from any root, hop counts (the all-pairs matrix is computed once, for
KMA), static routing tables, and whether positions keep every edge within
``r_c``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from planner.errors import InfeasibleError, TopologyError
from planner.geometry import Point

__all__ = ["EdgeViolation", "Topology"]

EdgeViolation = tuple[int, int, float]
"""An edge ``(a, b)`` and its length when that length exceeds the range."""


class Topology:
    """An undirected tree over UAV ids.

    Parameters
    ----------
    ids : iterable of int
        The UAVs. Duplicates are refused.
    edges : iterable of (int, int)
        The links of Ẽ. Each is stored as ``(min, max)``.

    Raises
    ------
    TopologyError
        If the graph is not a tree over exactly ``ids``.

    Examples
    --------
    >>> t = Topology([0, 1, 2, 3], [(0, 1), (1, 2), (1, 3)])
    >>> t.neighbors(1), t.hops(0, 3)
    ((0, 2, 3), 2)
    >>> t.routing_table(0)
    {1: 1, 2: 1, 3: 1}
    >>> Topology([0, 1, 2], [(0, 1), (1, 2), (2, 0)])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    planner.errors.TopologyError: topology has 3 edges for 3 UAVs: a tree needs 2 (...cycle?)
    >>> Topology([], []).ids
    ()
    """

    __slots__ = ("_adj", "_edges", "_hops", "_ids", "_index")

    def __init__(self, ids: Iterable[int], edges: Iterable[tuple[int, int]]) -> None:
        id_list = [int(i) for i in ids]
        if len(set(id_list)) != len(id_list):
            dup = sorted({i for i in id_list if id_list.count(i) > 1})
            raise TopologyError(f"duplicate UAV ids: {dup}")
        self._ids: tuple[int, ...] = tuple(sorted(id_list))
        self._index: dict[int, int] = {u: k for k, u in enumerate(self._ids)}
        adj: dict[int, set[int]] = {u: set() for u in self._ids}
        seen: set[tuple[int, int]] = set()
        for edge in edges:
            a, b = int(edge[0]), int(edge[1])
            for x in (a, b):
                if x not in adj:
                    raise TopologyError(f"edge ({a}, {b}) names unknown UAV {x}")
            if a == b:
                raise TopologyError(f"edge ({a}, {b}) is a self-loop")
            e = (min(a, b), max(a, b))
            if e in seen:
                raise TopologyError(f"edge {e} appears twice")
            seen.add(e)
            adj[a].add(b)
            adj[b].add(a)
        n = len(self._ids)
        if n and len(seen) != n - 1:
            hint = "is there a cycle?" if len(seen) > n - 1 else "it is disconnected"
            raise TopologyError(
                f"topology has {len(seen)} edges for {n} UAVs: a tree needs {n - 1} ({hint})"
            )
        self._adj: dict[int, tuple[int, ...]] = {u: tuple(sorted(v)) for u, v in adj.items()}
        self._edges: tuple[tuple[int, int], ...] = tuple(sorted(seen))
        if n:
            reached = self._bfs_order(self._ids[0])
            if len(reached) != n:
                missing = sorted(set(self._ids) - set(reached))
                raise TopologyError(f"topology is disconnected: {missing[:10]} unreachable")
        self._hops: npt.NDArray[np.int32] | None = None

    # -- structure ---------------------------------------------------------------

    @property
    def ids(self) -> tuple[int, ...]:
        """The UAV ids, sorted."""
        return self._ids

    @property
    def edges(self) -> tuple[tuple[int, int], ...]:
        """The edges as sorted ``(min, max)`` pairs."""
        return self._edges

    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, uav: object) -> bool:
        return uav in self._index

    def __repr__(self) -> str:
        return f"Topology(ids={list(self._ids)!r}, edges={list(self._edges)!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Topology):
            return NotImplemented
        return self._ids == other._ids and self._edges == other._edges

    def __hash__(self) -> int:
        return hash((self._ids, self._edges))

    def index(self, uav: int) -> int:
        """Position of ``uav`` in :attr:`ids` (the row of the hop matrix)."""
        try:
            return self._index[uav]
        except KeyError:
            raise TopologyError(f"unknown UAV id {uav}") from None

    def neighbors(self, uav: int) -> tuple[int, ...]:
        """Ẽ-neighbours of ``uav``, sorted."""
        try:
            return self._adj[uav]
        except KeyError:
            raise TopologyError(f"unknown UAV id {uav}") from None

    def degree(self, uav: int) -> int:
        """Number of Ẽ-neighbours."""
        return len(self.neighbors(uav))

    def _bfs_order(self, root: int) -> list[int]:
        order = [root]
        seen = {root}
        queue = deque([root])
        while queue:
            u = queue.popleft()
            for v in self._adj[u]:
                if v not in seen:
                    seen.add(v)
                    order.append(v)
                    queue.append(v)
        return order

    def bfs_tree(self, root: int) -> dict[int, int | None]:
        """Parent of every UAV in the BFS tree rooted at ``root`` (the root maps to None).

        Examples
        --------
        >>> Topology([0, 1, 2], [(0, 1), (1, 2)]).bfs_tree(1)
        {1: None, 0: 1, 2: 1}
        """
        self.neighbors(root)
        parent: dict[int, int | None] = {root: None}
        queue = deque([root])
        while queue:
            u = queue.popleft()
            for v in self._adj[u]:
                if v not in parent:
                    parent[v] = u
                    queue.append(v)
        return parent

    def path(self, a: int, b: int) -> list[int]:
        """The unique path from ``a`` to ``b`` over Ẽ, both ends included.

        Examples
        --------
        >>> Topology([0, 1, 2, 3], [(0, 1), (1, 2), (1, 3)]).path(0, 3)
        [0, 1, 3]
        """
        parent = self.bfs_tree(b)
        self.neighbors(a)
        out = [a]
        while out[-1] != b:
            nxt = parent[out[-1]]
            assert nxt is not None
            out.append(nxt)
        return out

    # -- hop counts and routing --------------------------------------------------

    @property
    def hop_matrix(self) -> npt.NDArray[np.int32]:
        """All-pairs hop counts, rows and columns in :attr:`ids` order (computed once)."""
        if self._hops is None:
            n = len(self._ids)
            hops = np.zeros((n, n), dtype=np.int32)
            if n > 1:
                from scipy.sparse import csr_matrix
                from scipy.sparse.csgraph import shortest_path

                rows = [self._index[a] for a, _ in self._edges]
                cols = [self._index[b] for _, b in self._edges]
                g = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
                hops = shortest_path(g, directed=False, unweighted=True).astype(np.int32)
            hops.setflags(write=False)
            self._hops = hops
        return self._hops

    def hops(self, a: int, b: int) -> int:
        """Hop count between ``a`` and ``b`` over Ẽ."""
        return int(self.hop_matrix[self.index(a), self.index(b)])

    def routing_table(self, uav: int) -> dict[int, int]:
        """Static routing table of ``uav``: next hop for every other UAV, over Ẽ."""
        self.neighbors(uav)
        table: dict[int, int] = {}
        queue: deque[tuple[int, int]] = deque()
        for v in self._adj[uav]:
            table[v] = v
            queue.append((v, v))
        while queue:
            u, first = queue.popleft()
            for v in self._adj[u]:
                if v != uav and v not in table:
                    table[v] = first
                    queue.append((v, first))
        return dict(sorted(table.items()))

    def routing_tables(self) -> dict[int, dict[int, int]]:
        """Every UAV's static routing table."""
        return {u: self.routing_table(u) for u in self._ids}

    # -- feasibility ---------------------------------------------------------------

    def edge_lengths(self, positions: Mapping[int, Point]) -> dict[tuple[int, int], float]:
        """Length of every edge at ``positions``."""
        out: dict[tuple[int, int], float] = {}
        for a, b in self._edges:
            pa, pb = positions[a], positions[b]
            out[(a, b)] = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
        return out

    def violations(
        self, positions: Mapping[int, Point], r_c: float, *, tol: float = 1e-6
    ) -> list[EdgeViolation]:
        """Edges longer than ``r_c + tol`` at ``positions``, as ``(a, b, length)``.

        Examples
        --------
        >>> t = Topology([0, 1], [(0, 1)])
        >>> t.violations({0: (0.0, 0.0), 1: (70.0, 0.0)}, 70.0)
        []
        >>> t.violations({0: (0.0, 0.0), 1: (70.5, 0.0)}, 70.0)
        [(0, 1, 70.5)]
        """
        missing = [u for u in self._ids if u not in positions]
        if missing:
            raise InfeasibleError(f"no position for UAVs {missing[:10]}")
        return [(a, b, d) for (a, b), d in self.edge_lengths(positions).items() if d > r_c + tol]

    def require_feasible(
        self, positions: Mapping[int, Point], r_c: float, *, tol: float = 1e-6
    ) -> None:
        """Raise :class:`InfeasibleError` naming the longest edge over ``r_c``, if any."""
        bad = self.violations(positions, r_c, tol=tol)
        if bad:
            a, b, d = max(bad, key=lambda v: v[2])
            raise InfeasibleError(
                f"{len(bad)} edge(s) longer than r_c = {r_c:g} m; longest ({a}, {b}) = {d:.3f} m"
            )

    # -- construction helpers ------------------------------------------------------

    @classmethod
    def from_parents(cls, parents: Sequence[int | None]) -> Topology:
        """A tree over ``0..n-1`` from a parent list (``None`` for the root).

        Examples
        --------
        >>> Topology.from_parents([None, 0, 0, 1]).edges
        ((0, 1), (0, 2), (1, 3))
        """
        edges = [(p, i) for i, p in enumerate(parents) if p is not None]
        return cls(range(len(parents)), edges)

"""Topology validation, BFS, hop counts and static routes."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Topology, TopologyError

from .swarms import random_swarm


@pytest.mark.parametrize(
    ("ids", "edges", "message"),
    [
        ([0, 1, 2], [(0, 1), (1, 2), (0, 2)], "cycle"),
        ([0, 1, 2, 3], [(0, 1), (2, 3)], "disconnected"),
        ([0, 1], [(0, 7)], "unknown UAV 7"),
        ([0, 1], [(1, 1)], "self-loop"),
        ([0, 1, 2], [(0, 1), (1, 0)], "twice"),
        ([0, 0, 1], [(0, 1)], "duplicate UAV ids"),
        ([0, 1, 2, 3], [(0, 1), (1, 2), (2, 0)], "unreachable"),
    ],
)
def test_bad_topologies_are_refused_with_a_reason(
    ids: list[int], edges: list[tuple[int, int]], message: str
) -> None:
    with pytest.raises(TopologyError, match=message):
        Topology(ids, edges)


def test_single_uav_and_empty_swarm() -> None:
    assert Topology([5], []).routing_table(5) == {}
    assert len(Topology([], [])) == 0


def test_unknown_id_in_queries() -> None:
    with pytest.raises(TopologyError, match="unknown UAV id 9"):
        Topology([0, 1], [(0, 1)]).neighbors(9)


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 60), seed=st.integers(0, 10_000))
def test_routes_follow_shortest_paths(k: int, seed: int) -> None:
    topo, _ = random_swarm(k, seed)
    tables = topo.routing_tables()
    H = topo.hop_matrix
    for a in topo.ids:
        assert set(tables[a]) == set(topo.ids) - {a}
        for b in topo.ids:
            if a == b:
                continue
            hop, n = a, 0
            while hop != b:
                hop = tables[hop][b]
                n += 1
                assert n <= k
            assert n == H[topo.index(a), topo.index(b)] == len(topo.path(a, b)) - 1
            assert tables[a][b] in topo.neighbors(a)


def test_bfs_tree_parents_are_neighbours() -> None:
    topo, _ = random_swarm(30, 3)
    parents = topo.bfs_tree(7)
    assert parents[7] is None
    for v, p in parents.items():
        if p is not None:
            assert p in topo.neighbors(v)
            assert topo.hops(7, v) == topo.hops(7, p) + 1

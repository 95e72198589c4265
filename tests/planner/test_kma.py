"""KMA: the scalar bid every agent computes equals the vectorised election."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Topology, anchors, coverage, elect_root, kma_bid, kma_bids

from .swarms import random_swarm


def test_root_that_disturbs_no_anchor_wins_over_a_nearer_one() -> None:
    # 0 - 1 - 2 in a line; 0 covers a target; the new target is between 0 and 1.
    topo = Topology([0, 1, 2], [(0, 1), (1, 2)])
    pos = {0: (0.0, 0.0), 1: (70.0, 0.0), 2: (140.0, 0.0)}
    cov = coverage(pos, {9: (-40.0, 0.0)}, 50.0)
    assert anchors(cov) == [0]
    tau = (200.0, 0.0)
    bids = {b.uav: b for b in kma_bids(topo, pos, [0], tau, r_s=50.0, r_c=70.0)}
    # anchor 0 is 200 m from tau: root 2 (2 hops) allows 50 + 140 = 190 < 200: disturbed;
    # root 1 (1 hop) allows 120: disturbed; root 0 itself: disturbed. All tie on 1,
    # so the nearest (2) wins.
    assert [bids[u].disturbed for u in (0, 1, 2)] == [1, 1, 1]
    assert elect_root(topo, pos, [0], tau, r_s=50.0, r_c=70.0) == 2
    # a target that anchor 0 can reach through two hops: root 2 disturbs nothing
    tau = (150.0, 30.0)
    assert elect_root(topo, pos, [0], tau, r_s=50.0, r_c=70.0) == 2


def test_ties_break_by_distance_then_id() -> None:
    topo = Topology([3, 4], [(3, 4)])
    pos = {3: (0.0, 0.0), 4: (0.0, 0.0)}
    assert elect_root(topo, pos, [], (10.0, 0.0), r_s=50.0, r_c=70.0) == 3


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 80), seed=st.integers(0, 10_000))
def test_scalar_bids_equal_vectorised_bids(k: int, seed: int) -> None:
    topo, pos = random_swarm(k, seed)
    rng = np.random.default_rng(seed)
    targets = {i: tuple(rng.uniform(-300, 300, 2)) for i in range(20)}
    anchor_ids = anchors(coverage(pos, targets, 50.0))
    tau = tuple(rng.uniform(-500, 500, 2))
    vec = kma_bids(topo, pos, anchor_ids, tau, r_s=50.0, r_c=70.0)
    for b in vec:
        assert kma_bid(b.uav, topo, pos, anchor_ids, tau, r_s=50.0, r_c=70.0) == b

"""TP3 + ULMC: properties over random swarms, and an adversarial set."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import (
    AskHelp,
    InfeasibleError,
    Move,
    Obstacle,
    Stuck,
    TerminationError,
    Topology,
    coverage,
    plan_target,
    tp3,
    tpub_step,
    ulmc,
)

from .swarms import assert_plan_keeps_topology, assert_speeds, random_swarm

R_C, R_S, V = 70.0, 50.0, 20.0


def check(topo: Topology, pos: dict, tau: tuple, existing: dict | None = None, **kw) -> dict:
    """Plan a target, fly it with ULMC, and check every invariant; return destinations."""
    r_s = kw.pop("r_s", R_S)
    r_c = kw.pop("r_c", R_C)
    plan = plan_target(topo, pos, tau, existing or {}, r_c=r_c, r_s=r_s, **kw)
    dest = plan.result.destinations
    assert not topo.violations(dest, r_c)
    assert math.dist(dest[plan.root], tau) <= r_s + 1e-9
    motion = ulmc(pos, dest, v_max=V)
    assert_plan_keeps_topology(topo, motion, r_c)
    assert_speeds(motion, V)
    for o in kw.get("obstacles", ()):
        for p in dest.values():
            assert math.dist(p, (o.x, o.y)) >= o.r - 1e-9
    return dest


@settings(max_examples=80, deadline=None)
@given(k=st.integers(1, 100), seed=st.integers(0, 100_000), targets=st.integers(0, 30))
def test_random_swarms_cover_the_target_and_keep_the_topology(
    k: int, seed: int, targets: int
) -> None:
    topo, pos = random_swarm(k, seed)
    rng = np.random.default_rng(seed)
    existing = {i: tuple(rng.uniform(-400, 400, 2)) for i in range(targets)}
    tau = tuple(rng.uniform(-600, 600, 2))
    check(topo, pos, tau, existing)


@settings(max_examples=30, deadline=None)
@given(k=st.integers(2, 40), seed=st.integers(0, 100_000), margin=st.floats(0.5, 20))
def test_margin_shortens_every_edge_tp3_touches(k: int, seed: int, margin: float) -> None:
    topo, pos = random_swarm(k, seed, spread=0.7)  # every edge already within r_c - 21
    tau = tuple(np.random.default_rng(seed).uniform(-500, 500, 2))
    dest = check(topo, pos, tau, margin=margin)
    assert not topo.violations(dest, R_C - margin)


def test_line_of_30_with_a_target_2_km_away() -> None:
    ids = list(range(30))
    topo = Topology(ids, [(i, i + 1) for i in range(29)])
    pos = {i: (i * 69.0, 0.0) for i in ids}
    dest = check(topo, pos, (29 * 69.0 + 2000.0, 0.0))
    # the far end had to be pulled along: the whole line is stretched towards the target
    assert dest[0][0] > 1000.0


def test_line_pulled_sideways() -> None:
    ids = list(range(30))
    topo = Topology(ids, [(i, i + 1) for i in range(29)])
    pos = {i: (i * 60.0, 0.0) for i in ids}
    check(topo, pos, (0.0, 2000.0))


def test_star() -> None:
    topo = Topology(range(13), [(0, i) for i in range(1, 13)])
    pos = {0: (0.0, 0.0)} | {
        i: (65 * math.cos(i * math.pi / 6), 65 * math.sin(i * math.pi / 6)) for i in range(1, 13)
    }
    existing = {i: pos[i] for i in range(1, 13)}
    check(topo, pos, (400.0, 100.0), existing)


def test_all_uavs_collinear_with_the_target() -> None:
    topo = Topology(range(6), [(i, i + 1) for i in range(5)])
    pos = {i: (i * 70.0, 0.0) for i in range(6)}
    check(topo, pos, (-500.0, 0.0))
    check(topo, pos, (2 * 70.0, 0.0))


def test_target_exactly_on_a_uav_needs_no_motion() -> None:
    topo, pos = random_swarm(10, 4)
    plan = plan_target(topo, pos, pos[6], {}, r_c=R_C, r_s=R_S)
    assert plan.result.steps == 0
    assert plan.result.destinations == pos


def test_two_targets_at_the_same_point() -> None:
    topo, pos = random_swarm(12, 5)
    tau = (350.0, -120.0)
    dest = check(topo, pos, tau)
    again = plan_target(topo, dest, tau, {0: tau}, r_c=R_C, r_s=R_S)
    assert again.result.steps == 0
    assert again.result.destinations == dest


def test_sensing_range_larger_than_communication_range() -> None:
    topo, pos = random_swarm(15, 6)
    rng = np.random.default_rng(6)
    existing = {i: tuple(rng.uniform(-200, 200, 2)) for i in range(10)}
    check(topo, pos, (500.0, 300.0), existing, r_s=120.0)


def test_target_behind_an_obstacle() -> None:
    topo = Topology(range(4), [(0, 1), (1, 2), (2, 3)])
    pos = {i: (-100.0 - 60.0 * i, 0.0) for i in range(4)}
    wall = Obstacle(0.0, 0.0, 60.0)
    tau = (100.0, 0.0)
    dest = check(topo, pos, tau, obstacles=[wall])
    assert all(math.dist(p, (0.0, 0.0)) >= 60.0 - 1e-9 for p in dest.values())


def test_covered_targets_are_kept_when_possible() -> None:
    # UAV 1 covers a target and the root (0) can reach the new one without moving it.
    topo = Topology([0, 1], [(0, 1)])
    pos = {0: (0.0, 0.0), 1: (-60.0, 0.0)}
    existing = {5: (-60.0, 0.0)}
    dest = check(topo, pos, (60.0, 0.0), existing)
    cov = coverage(dest, existing, R_S)
    assert 5 in cov[1]


def test_a_uav_lets_a_target_go_when_it_must() -> None:
    topo = Topology([0, 1], [(0, 1)])
    pos = {0: (0.0, 0.0), 1: (-60.0, 0.0)}
    existing = {5: (-100.0, 0.0)}
    plan = plan_target(topo, pos, (300.0, 0.0), existing, r_c=R_C, r_s=R_S)
    assert plan.result.dropped == {1: (5,)}


def test_infeasible_start_is_refused() -> None:
    topo = Topology([0, 1], [(0, 1)])
    with pytest.raises(InfeasibleError, match="longer than r_c"):
        tp3(topo, {0: (0.0, 0.0), 1: (80.0, 0.0)}, (0.0, 0.0), 0, {}, r_c=R_C, r_s=R_S)


def test_step_cap_raises_a_clear_error() -> None:
    topo = Topology(range(10), [(i, i + 1) for i in range(9)])
    pos = {i: (i * 70.0, 0.0) for i in range(10)}
    with pytest.raises(TerminationError, match=r"step cap 5 reached; root 9 at"):
        tp3(topo, pos, (3000.0, 0.0), 9, {}, r_c=R_C, r_s=R_S, max_steps=5)


def test_unreachable_target_behind_a_ring_of_obstacles_raises() -> None:
    topo = Topology([0, 1], [(0, 1)])
    pos = {0: (0.0, 0.0), 1: (-50.0, 0.0)}
    angles = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    ring = [Obstacle(300 + 80 * math.cos(a), 80 * math.sin(a), 45.0) for a in angles]
    with pytest.raises(TerminationError):
        tp3(topo, pos, (300.0, 0.0), 0, {}, r_c=R_C, r_s=10.0, obstacles=ring)


def test_tpub_step_never_names_its_parent() -> None:
    # held only by its parent: nobody else to ask
    step = tpub_step((0.0, 0.0), (100.0, 0.0), {1: (-70.0, 0.0)}, {}, r_c=70, r_s=50, parent=1)
    assert isinstance(step, Stuck)
    step = tpub_step((0.0, 0.0), (100.0, 0.0), {1: (-70.0, 0.0)}, {}, r_c=70, r_s=50)
    assert step == AskHelp(1)
    assert isinstance(tpub_step((0.0, 0.0), (10.0, 0.0), {}, {}, r_c=70, r_s=50), Move)

"""The coverage baselines keep the promises their readings make (docs/interpretations.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.online import simulate
from experiments.scenario import generate
from planner import Topology
from planner.baselines import (
    covered_ids,
    expected_coverage,
    lens_area,
    mc_fixed,
    recfg,
    spanning_topology,
    star,
    stba,
)
from planner.baselines.c3run import bottleneck_length

from .swarms import assert_plan_keeps_topology, random_swarm

R_S, R_C = 50.0, 70.0


def targets_of(seed: int, n: int) -> dict[int, tuple[float, float]]:
    return {t.id: (t.x, t.y) for t in generate(1, n, seed).targets}


@settings(max_examples=25, deadline=None)
@given(k=st.integers(1, 60), n=st.integers(0, 40), seed=st.integers(0, 10_000))
def test_stba_is_connected_to_the_sink_and_covers_it(k: int, n: int, seed: int) -> None:
    topo, pos = random_swarm(k, seed)
    targets = targets_of(seed, n)
    sink = targets[n - 1] if n else (123.0, -45.0)
    dep = stba(pos, targets, sink, r_s=R_S, r_c=R_C)
    assert set(dep.positions) == set(topo.ids)
    assert bottleneck_length(dep.positions) <= R_C  # the disk graph is connected at r_c
    assert min(math.dist(p, sink) for p in dep.positions.values()) <= R_S
    assert dep.covered == covered_ids(dep.positions, targets, R_S)
    if n:
        assert (n - 1) in dep.covered


def test_stba_covers_everything_given_enough_uavs() -> None:
    targets = targets_of(4, 30)
    _, pos = random_swarm(120, 4)
    dep = stba(pos, targets, targets[0], r_s=R_S, r_c=R_C)
    assert dep.covered == frozenset(targets)


def test_stba_prefers_many_targets_per_uav() -> None:
    # Sink at 0; a cluster of three 140 m east, one lone target 140 m west; 4 UAVs.
    targets = {1: (140.0, 0.0), 2: (150.0, 10.0), 3: (150.0, -10.0), 4: (-140.0, 0.0)}
    _, pos = random_swarm(4, 1)
    dep = stba(pos, targets, (0.0, 0.0), r_s=R_S, r_c=R_C)
    assert {1, 2, 3} <= dep.covered


@settings(max_examples=15, deadline=None)
@given(k=st.integers(1, 40), n=st.integers(1, 40), seed=st.integers(0, 10_000))
def test_star_is_a_star_and_beats_any_single_disk(k: int, n: int, seed: int) -> None:
    targets = targets_of(seed, n)
    dep = star(targets, k, r_s=R_S, r_c=R_C)
    hub = dep.positions[0]
    assert len(dep.positions) == k
    assert all(math.dist(hub, p) <= R_C for p in dep.positions.values())
    assert dep.covered == covered_ids(dep.positions, targets, R_S)
    best_disk = max(len(covered_ids({0: p}, targets, R_S)) for p in targets.values())
    assert len(dep.covered) >= best_disk
    within = max(
        sum(math.dist(p, q) <= R_C + R_S for q in targets.values()) for p in dep.positions.values()
    )
    assert len(dep.covered) <= max(within, best_disk)


def test_exp_is_the_area_ratio() -> None:
    topo, _ = random_swarm(25, 0)
    area = 25 * math.pi * R_S**2 - 24 * lens_area(R_S, R_C)
    assert expected_coverage(topo, 50, r_s=R_S, r_c=R_C, area_m2=1e6) == pytest.approx(
        50 * area / 1e6
    )
    # r_c >= 2 r_s: no overlap; a tiny area caps the expectation at every target.
    assert expected_coverage(topo, 50, r_s=R_S, r_c=100.0, area_m2=1e6) == pytest.approx(
        50 * 25 * math.pi * R_S**2 / 1e6
    )
    assert expected_coverage(topo, 50, r_s=R_S, r_c=R_C, area_m2=1.0) == 50
    sizes = [
        expected_coverage(random_swarm(k, 0)[0], 50, r_s=R_S, r_c=R_C, area_m2=1e6)
        for k in (1, 10, 50)
    ]
    assert sizes == sorted(sizes)


@pytest.mark.parametrize("seed", range(6))
def test_mc_fixed_is_feasible_and_optimal_beats_tpmp(seed: int) -> None:
    sc = generate(3, 6, seed)
    targets = {t.id: (t.x, t.y) for t in sc.targets}
    mc = mc_fixed(sc.topology, targets, r_s=R_S, r_c=R_C, time_limit_s=20.0, sides=16)
    assert mc.optimal and mc.gap == pytest.approx(0.0, abs=1e-6)
    assert not sc.topology.violations(mc.positions, R_C, tol=0.0)
    assert len(mc.covered) >= math.floor(mc.bound + 1e-6)  # exact disks cover what the model does
    tpmp = simulate(sc)
    assert len(mc.covered) >= tpmp.metrics["final_coverage"]


def test_mc_fixed_reports_the_gap_when_the_time_runs_out() -> None:
    sc = generate(25, 50, 2)
    targets = {t.id: (t.x, t.y) for t in sc.targets}
    mc = mc_fixed(sc.topology, targets, r_s=R_S, r_c=R_C, time_limit_s=2.0)
    assert not mc.optimal and "time limit" in mc.status.lower()
    assert mc.gap > 0
    if mc.positions:
        assert not sc.topology.violations(mc.positions, R_C, tol=0.0)


def test_spanning_topology_is_the_minimum_tree() -> None:
    rng = np.random.default_rng(3)
    pts = {u: (float(x), float(y)) for u, (x, y) in enumerate(rng.uniform(0, 200, (30, 2)))}
    tree = spanning_topology(pts, 1e9)
    total = sum(math.dist(pts[a], pts[b]) for a, b in tree.edges)
    # Prim's bottleneck equals the MST's longest edge.
    assert max(math.dist(pts[a], pts[b]) for a, b in tree.edges) == pytest.approx(
        bottleneck_length(pts)
    )
    chain = Topology.from_parents([None, *range(29)])
    assert total <= sum(math.dist(pts[a], pts[b]) for a, b in chain.edges)


@settings(max_examples=10, deadline=None)
@given(k=st.integers(2, 40), n=st.integers(1, 30), seed=st.integers(0, 10_000))
def test_recfg_keeps_the_old_tree_then_the_new_one(k: int, n: int, seed: int) -> None:
    topo, pos = random_swarm(k, seed)
    targets = targets_of(seed, n)
    dep, rec = recfg(topo, pos, targets, targets[0], r_s=R_S, r_c=R_C, v_max=20.0)
    assert rec.positions == dep.positions
    assert not rec.topology.violations(dep.positions, R_C, tol=0.0)
    for i, plan in enumerate(rec.plans):
        assert_plan_keeps_topology(rec.topology_of(i), plan, R_C)

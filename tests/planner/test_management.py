"""Topology management (§5): recovery, §5.1 routes, arrival, reconfiguration, C3RUN."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import (
    InfeasibleError,
    MotionPlan,
    Point,
    TerminationError,
    Topology,
    TopologyError,
    join,
    reconfigure,
    recover,
    recovery_routes,
    recovery_routing_tables,
)
from planner.baselines import c3run
from planner.baselines.c3run import bottleneck_length

from .swarms import random_swarm

R_C, V = 70.0, 20.0
BREAKPOINTS = (0.0, 0.25, 0.5, 0.75, 1.0)


def longest(edges: Iterable[tuple[int, int]], pos: Mapping[int, Point]) -> float:
    return max((math.dist(pos[a], pos[b]) for a, b in edges), default=0.0)


def assert_edges_hold(plan: MotionPlan, edges: Iterable[tuple[int, int]], r_c: float) -> None:
    edges = list(edges)
    for s in BREAKPOINTS:
        at = plan.positions(plan.t_dep + s * plan.t_move)
        assert longest(edges, at) <= r_c + 1e-6, f"an edge exceeds r_c at s={s}"


def assert_chained(plans: tuple[MotionPlan, ...], start: Mapping[int, Point]) -> None:
    here, t = dict(start), 0.0
    for m in plans:
        assert dict(m.start) == here
        assert m.t_dep == pytest.approx(t)
        here, t = dict(m.dest), m.t_end


def check_recovery(topo: Topology, pos: dict[int, Point], failed: int, **kw: float) -> None:
    """Run a recovery and check every invariant of Alg. 5 and Theorem 2."""
    r = recover(topo, pos, failed, r_c=R_C, v_max=V, **kw)  # type: ignore[arg-type]
    rest = [u for u in topo.ids if u != failed]
    forest = [e for e in topo.edges if failed not in e]
    neighbors = topo.neighbors(failed)
    # Ẽ' is a tree (Topology validates it) over the rest: forest plus hub links.
    assert r.topology.ids == tuple(rest)
    assert set(r.topology.edges) == set(forest) | set(r.links)
    if neighbors:
        assert r.hub == max(neighbors)
        assert sorted(r.links) == sorted((min(o, r.hub), max(o, r.hub)) for o in neighbors
                                         if o != r.hub)
    assert not r.topology.violations(r.positions, R_C, tol=0.0)
    # The motion: back to back from the start to the end, the forest holding throughout.
    assert_chained(r.plans, {u: pos[u] for u in rest})
    if r.plans:
        assert dict(r.plans[-1].dest) == r.positions
    assert len(r.plans) == r.steps
    for m in (*r.plans, r.direct):
        assert_edges_hold(m, forest, R_C)
    for m in r.plans:
        for u in m.start:
            assert m.speed(u) <= V * (1 + 1e-9)
    assert r.delay == pytest.approx(sum(m.t_move for m in r.plans))
    # The straight plan to the same end is never longer (triangle inequality).
    direct = math.fsum(math.dist(r.direct.start[u], r.direct.dest[u]) for u in rest)
    assert r.distance >= direct - 1e-9
    # §5.1 rules: the shortest paths over Ẽ', no hop count grows (Theorem 2).
    routes = recovery_routes(topo, failed)
    for (o, d), path in routes.items():
        assert list(path) == r.topology.path(o, d)
        assert len(path) - 1 <= topo.hops(o, d)
    assert len(routes) == len(rest) * (len(rest) - 1)
    assert recovery_routing_tables(topo, failed) == r.topology.routing_tables()


def stretched_swarm(k: int, seed: int) -> tuple[Topology, dict[int, Point]]:
    """A random tree whose every edge is 0.9-1.0 r_c long, so groups must follow their root."""
    topo, _ = random_swarm(k, seed)
    rng = np.random.default_rng(seed + 1)
    pos: dict[int, Point] = {0: (0.0, 0.0)}
    for v, parent in sorted(topo.bfs_tree(0).items()):
        if parent is None:
            continue
        rho, phi = rng.uniform(0.9, 1.0) * R_C, rng.uniform(0, 2 * math.pi)
        pos[v] = (pos[parent][0] + rho * math.cos(phi), pos[parent][1] + rho * math.sin(phi))
    return topo, pos


# -- recovery: hand-made cases -------------------------------------------------------------


def test_star_whose_centre_fails() -> None:
    # Centre 0, leaves 1-4 at 60 m N/E/S/W; leaf 1 has a child 5 further out.
    topo = Topology(range(6), [(0, 1), (0, 2), (0, 3), (0, 4), (1, 5)])
    pos = {0: (0.0, 0.0), 1: (0.0, 60.0), 2: (60.0, 0.0), 3: (0.0, -60.0), 4: (-60.0, 0.0),
           5: (0.0, 125.0)}
    r = recover(topo, pos, 0, r_c=R_C, v_max=V)
    assert r.hub == 4
    assert set(r.topology.edges) == {(1, 5), (1, 4), (2, 4), (3, 4)}
    assert r.steps > 0
    assert r.positions[5] != pos[5]  # 1's group followed it
    assert math.dist(r.positions[1], r.positions[5]) <= R_C
    check_recovery(topo, pos, 0)


def test_line_whose_middle_fails() -> None:
    topo = Topology(range(5), [(0, 1), (1, 2), (2, 3), (3, 4)])
    pos = {i: (60.0 * (i - 2), 0.0) for i in range(5)}
    r = recover(topo, pos, 2, r_c=R_C, v_max=V, epsilon=2.5)
    assert r.hub == 3
    assert r.links == ((1, 3),)
    assert set(r.topology.edges) == {(0, 1), (1, 3), (3, 4)}
    # Both ends walk in 2.5 m steps until 70 m apart. The outer UAVs follow by TP3 once
    # their edge reaches r_c (at -50 m): as the root's helpers they aim at the step point
    # itself and jump there (72.5 m), the TP3 leapfrog. TP3 plans 1 µm short of r_c, so
    # after 10 steps the ends are 70.000002 m apart and need an 11th.
    assert r.steps == 11
    assert r.positions[1] == pytest.approx((-32.5, 0.0))
    assert r.positions[3] == pytest.approx((32.5, 0.0))
    assert r.positions[0] == pytest.approx((-47.5, 0.0))
    assert r.distance == pytest.approx(2 * 27.5 + 2 * 72.5)
    check_recovery(topo, pos, 2, epsilon=2.5)


def test_a_leaf_fails_and_nobody_moves() -> None:
    topo, pos = random_swarm(20, 3)
    leaf = next(u for u in topo.ids if topo.degree(u) == 1)
    r = recover(topo, pos, leaf, r_c=R_C, v_max=V)
    assert r.plans == () and r.steps == 0 and r.links == ()
    assert r.distance == 0.0 and r.delay == 0.0
    assert r.positions == {u: pos[u] for u in topo.ids if u != leaf}
    check_recovery(topo, pos, leaf)


def test_hub_is_the_largest_id_and_links_everyone() -> None:
    topo = Topology([3, 5, 7, 10, 42], [(10, 3), (10, 5), (10, 7), (10, 42)])
    pos = {10: (0.0, 0.0), 3: (65.0, 0.0), 5: (0.0, 65.0), 7: (-65.0, 0.0), 42: (0.0, -65.0)}
    r = recover(topo, pos, 10, r_c=R_C, v_max=V)
    assert r.hub == 42
    assert sorted(r.links) == [(3, 42), (5, 42), (7, 42)]
    check_recovery(topo, pos, 10)


def test_neighbours_already_in_range_link_without_moving() -> None:
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos = {0: (-30.0, 0.0), 1: (0.0, 0.0), 2: (30.0, 0.0)}
    r = recover(topo, pos, 1, r_c=R_C, v_max=V)
    assert r.links == ((0, 2),) and r.plans == ()


def test_last_position_can_differ_from_the_table() -> None:
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos = {0: (-60.0, 0.0), 2: (60.0, 0.0)}  # 1 is gone; only its last report is known
    r = recover(topo, pos, 1, r_c=R_C, v_max=V, last=(0.0, 0.0), epsilon=5.0)
    assert r.positions == {0: (-35.0, 0.0), 2: (35.0, 0.0)}
    with pytest.raises(InfeasibleError, match="no position for UAVs \\[1\\]"):
        recover(topo, pos, 1, r_c=R_C, v_max=V)


def test_step_cap_raises_with_the_state() -> None:
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos = {0: (-60.0, 0.0), 1: (0.0, 0.0), 2: (60.0, 0.0)}
    with pytest.raises(TerminationError, match=r"step cap 3: hub 2 .* not yet linked to \{0: "):
        recover(topo, pos, 1, r_c=R_C, v_max=V, epsilon=1.0, max_steps=3)


def test_bad_inputs_are_refused() -> None:
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos = {0: (-60.0, 0.0), 1: (0.0, 0.0), 2: (60.0, 0.0)}
    with pytest.raises(TopologyError, match="unknown UAV id 9"):
        recover(topo, pos, 9, r_c=R_C, v_max=V)
    with pytest.raises(InfeasibleError, match="over r_c"):
        recover(topo, {**pos, 2: (200.0, 0.0)}, 0, r_c=R_C, v_max=V)
    with pytest.raises(InfeasibleError, match="epsilon"):
        recover(topo, pos, 1, r_c=R_C, v_max=V, epsilon=0.0)


# -- recovery: properties -------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(k=st.integers(2, 60), seed=st.integers(0, 100_000), pick=st.integers(0, 10_000),
       stretched=st.booleans())
def test_random_recoveries_converge_and_keep_every_invariant(
    k: int, seed: int, pick: int, stretched: bool
) -> None:
    topo, pos = stretched_swarm(k, seed) if stretched else random_swarm(k, seed)
    inner = [u for u in topo.ids if topo.degree(u) >= 2] or list(topo.ids)
    check_recovery(topo, pos, inner[pick % len(inner)])


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("swarm", [random_swarm, stretched_swarm])
def test_sixty_uav_recoveries_of_every_kind_of_inner_uav(swarm: object, seed: int) -> None:
    topo, pos = swarm(60, seed)  # type: ignore[operator]
    rng = np.random.default_rng(seed)
    for degree in (2, 3):
        inner = [u for u in topo.ids if topo.degree(u) == degree]
        for failed in rng.choice(inner, size=min(2, len(inner)), replace=False):
            check_recovery(topo, pos, int(failed))


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 60), seed=st.integers(0, 100_000), pick=st.integers(0, 10_000),
       hub_pick=st.integers(0, 10))
def test_route_rules_never_add_hops_for_any_hub(k: int, seed: int, pick: int,
                                                hub_pick: int) -> None:
    topo, _ = random_swarm(k, seed, max_degree=5)
    failed = topo.ids[pick % k]
    neighbors = topo.neighbors(failed)
    hub = neighbors[hub_pick % len(neighbors)] if neighbors else None
    routes = recovery_routes(topo, failed, hub)
    rest = [u for u in topo.ids if u != failed]
    links = [(min(o, hub), max(o, hub)) for o in neighbors if hub is not None and o != hub]
    new = Topology(rest, [e for e in topo.edges if failed not in e] + links)
    for (o, d), path in routes.items():
        assert len(path) - 1 <= topo.hops(o, d)  # Theorem 2
        assert len(path) - 1 == new.hops(o, d)
        assert failed not in path
    assert recovery_routing_tables(topo, failed, hub) == new.routing_tables()


def test_route_rules_by_example() -> None:
    # 0-1-2-3 with 4 hanging off 2; 2 fails, hub 4.
    topo = Topology(range(5), [(0, 1), (1, 2), (2, 3), (2, 4)])
    routes = recovery_routes(topo, 2)
    assert routes[(0, 4)] == (0, 1, 4)  # rule 1: u_l removed next to the hub
    assert routes[(4, 3)] == (4, 3)  # rule 1, the other direction
    assert routes[(0, 3)] == (0, 1, 4, 3)  # rule 2: u_l replaced by the hub
    assert routes[(0, 1)] == (0, 1)  # rule 3: unchanged
    with pytest.raises(TopologyError, match="not an Ẽ-neighbour"):
        recovery_routes(topo, 2, hub=0)


# -- arrival --------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(k=st.integers(1, 60), seed=st.integers(0, 100_000), pick=st.integers(0, 10_000),
       rho=st.floats(0.0, R_C), phi=st.floats(0.0, 2 * math.pi))
def test_arrival_joins_the_nearest_member_as_a_leaf(
    k: int, seed: int, pick: int, rho: float, phi: float
) -> None:
    topo, pos = random_swarm(k, seed)
    anchor = pos[topo.ids[pick % k]]
    p = (anchor[0] + rho * math.cos(phi), anchor[1] + rho * math.sin(phi))
    a = join(topo, pos, 1000, p, r_c=R_C)
    assert a.parent is not None
    dist = {u: math.dist(pos[u], p) for u in topo.ids}
    assert dist[a.parent] == min(dist.values()) <= R_C
    assert a.topology.neighbors(1000) == (a.parent,)
    assert set(a.topology.edges) == {*topo.edges, (a.parent, 1000)}
    old = topo.routing_tables()
    for u, table in a.routing_tables.items():
        if u == 1000:
            assert table == dict.fromkeys(topo.ids, a.parent)
            continue
        assert {d: h for d, h in table.items() if d != 1000} == old[u]  # nothing else changes
        assert table[1000] == (1000 if u == a.parent else old[u][a.parent])


def test_arrival_is_refused_out_of_range_or_twice() -> None:
    topo, pos = random_swarm(10, 1)
    far = (max(p[0] for p in pos.values()) + R_C + 1.0, 0.0)
    with pytest.raises(InfeasibleError, match="nobody within r_c"):
        join(topo, pos, 99, far, r_c=R_C)
    with pytest.raises(TopologyError, match="already in the swarm"):
        join(topo, pos, 3, pos[3], r_c=R_C)


def test_arrival_ties_go_to_the_lower_id() -> None:
    topo = Topology([4, 9], [(4, 9)])
    a = join(topo, {4: (-10.0, 0.0), 9: (10.0, 0.0)}, 1, (0.0, 5.0), r_c=R_C)
    assert a.parent == 4


# -- reconfiguration ------------------------------------------------------------------------


def check_reconfiguration(old: Topology, new: Topology, pos: dict[int, Point], method: str,
                          targets: dict[int, Point] | None = None) -> float:
    r = reconfigure(old, new, pos, r_c=R_C, v_max=V, method=method,  # type: ignore[arg-type]
                    targets=targets)
    assert_chained(r.plans, pos)
    for i, m in enumerate(r.plans):
        assert_edges_hold(m, r.topology_of(i).edges, R_C)
    assert not old.violations(r.at_switch, R_C, tol=0.0)
    assert not new.violations(r.at_switch, R_C, tol=0.0)
    assert r.switch == (0 if r.method == "switch" else 1)
    if r.switch:
        assert dict(r.plans[r.switch - 1].dest) == r.at_switch
    assert r.positions == (r.at_switch if targets is None else targets)
    if r.method == "shrink":  # Theorem 4's premise: contracting never lengthens an edge
        for a, b in old.edges:
            assert math.dist(r.at_switch[a], r.at_switch[b]) <= math.dist(pos[a], pos[b]) + 1e-9
    return r.objective


@settings(max_examples=20, deadline=None)
@given(k=st.integers(2, 40), seed=st.integers(0, 100_000), with_targets=st.booleans())
def test_reconfiguration_keeps_old_then_new_and_the_solver_beats_shrink(
    k: int, seed: int, with_targets: bool
) -> None:
    old, pos = random_swarm(k, seed)
    new, targets = random_swarm(k, seed + 1)
    shift = np.random.default_rng(seed).uniform(-300, 300, 2)
    targets = {u: (p[0] + shift[0], p[1] + shift[1]) for u, p in targets.items()}
    goal = targets if with_targets else None
    shrink = check_reconfiguration(old, new, pos, "shrink", goal)
    solver = check_reconfiguration(old, new, pos, "solver", goal)
    assert solver <= shrink + 1e-6 * (1.0 + shrink)


def test_shrink_stops_at_the_smallest_fraction() -> None:
    old, pos = random_swarm(30, 7)
    new, _ = random_swarm(30, 8)
    r = reconfigure(old, new, pos, r_c=R_C, v_max=V)
    assert r.method == "shrink" and 0 < r.fraction < 1
    assert longest(new.edges, r.at_switch) == pytest.approx(R_C, abs=1e-5)  # tight: no earlier s
    cx, cy = np.mean([pos[u] for u in old.ids], axis=0)
    for u in old.ids:  # every UAV on its straight line to the centroid, at the same fraction
        expected = (pos[u][0] + r.fraction * (cx - pos[u][0]),
                    pos[u][1] + r.fraction * (cy - pos[u][1]))
        assert r.at_switch[u] == pytest.approx(expected)


def test_already_feasible_switches_in_place() -> None:
    old, pos = random_swarm(12, 2)
    r = reconfigure(old, old, pos, r_c=R_C, v_max=V, method="solver")
    assert r.method == "switch" and r.plans == () and r.objective == 0.0
    moved = {u: (p[0] + 100.0, p[1]) for u, p in pos.items()}
    r = reconfigure(old, old, pos, r_c=R_C, v_max=V, targets=moved)
    assert r.switch == 0 and len(r.plans) == 1 and r.positions == moved


def test_reconfiguration_refuses_bad_inputs() -> None:
    old, pos = random_swarm(5, 2)
    with pytest.raises(TopologyError, match="keep the UAVs"):
        reconfigure(old, Topology(range(6), [(i, i + 1) for i in range(5)]), pos, r_c=R_C,
                    v_max=V)
    new, _ = random_swarm(5, 3)
    line = Topology(range(3), [(0, 1), (1, 2)])
    ends = {0: (-60.0, 0.0), 1: (0.0, 0.0), 2: (60.0, 0.0)}
    with pytest.raises(InfeasibleError, match="unknown reconfiguration method"):
        reconfigure(line, Topology(range(3), [(0, 2), (1, 2)]), ends, r_c=R_C, v_max=V,
                    method="teleport")  # type: ignore[arg-type]
    with pytest.raises(InfeasibleError, match="longer than r_c"):
        reconfigure(Topology(range(3), [(0, 2), (1, 2)]), line, ends, r_c=R_C, v_max=V)
    far = {u: (300.0 * u, 0.0) for u in pos}
    with pytest.raises(InfeasibleError, match="longer than r_c"):
        reconfigure(old, new, pos, r_c=R_C, v_max=V, targets=far)


# -- C3RUN ----------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(k=st.integers(3, 60), seed=st.integers(0, 100_000), pick=st.integers(0, 10_000))
def test_c3run_stops_at_the_smallest_contraction(k: int, seed: int, pick: int) -> None:
    topo, pos = random_swarm(k, seed, spread=1.0)
    failed = topo.ids[pick % k]
    rest = {u: p for u, p in pos.items() if u != failed}
    forest = [e for e in topo.edges if failed not in e]
    for until in ("connected", "relinked"):
        c = c3run(topo, pos, failed, r_c=R_C, v_max=V, until=until)  # type: ignore[arg-type]
        assert_edges_hold(c.plan, forest, R_C)
        for u, p in c.positions.items():  # on the line to p_last, at the common fraction
            want = (p[0] - pos[failed][0], p[1] - pos[failed][1])
            have = (rest[u][0] - pos[failed][0], rest[u][1] - pos[failed][1])
            assert want == pytest.approx(((1 - c.fraction) * have[0], (1 - c.fraction) * have[1]),
                                         abs=1e-9)
        if until == "connected":
            assert bottleneck_length(c.positions) <= R_C
            if c.fraction > 1e-6:
                assert bottleneck_length(rest) * (1 - c.fraction + 1e-6) > R_C
        else:
            nb = topo.neighbors(failed)
            hub = max(nb)
            assert all(math.dist(c.positions[o], c.positions[hub]) <= R_C for o in nb)


def test_c3run_moves_everyone_where_tpmp_moves_the_neighbours() -> None:
    # The outer UAVs are 40 m behind the failed UAV's neighbours: TPMP leaves them alone.
    topo = Topology(range(5), [(0, 1), (1, 2), (2, 3), (3, 4)])
    pos = {0: (-100.0, 0.0), 1: (-60.0, 0.0), 2: (0.0, 0.0), 3: (60.0, 0.0), 4: (100.0, 0.0)}
    ours = recover(topo, pos, 2, r_c=R_C, v_max=V, epsilon=1.0)
    theirs = c3run(topo, pos, 2, r_c=R_C, v_max=V, until="relinked")
    assert ours.positions[0] == pos[0] and ours.positions[4] == pos[4]
    assert all(theirs.positions[u] != pos[u] for u in (0, 1, 3, 4))
    assert ours.distance == pytest.approx(50.0)
    assert theirs.distance == pytest.approx(50.0 + 2 * 100.0 * 25.0 / 60.0, abs=1e-4)

"""Random swarms for planner property tests, and the invariants every plan must keep."""

from __future__ import annotations

import math

import numpy as np

from planner import MotionPlan, PlannerError, Point, Topology, plan_target


def random_swarm(
    k: int, seed: int, *, r_c: float = 70.0, max_degree: int = 3, spread: float = 0.95
) -> tuple[Topology, dict[int, Point]]:
    """A random tree of maximum degree ``max_degree`` and positions that keep it."""
    rng = np.random.default_rng(seed)
    parents: list[int | None] = [None]
    degree = [0] * k
    pos: dict[int, Point] = {0: (0.0, 0.0)}
    for v in range(1, k):
        choices = [u for u in range(v) if degree[u] < max_degree]
        p = int(choices[rng.integers(len(choices))])
        parents.append(p)
        degree[p] += 1
        degree[v] += 1
        rho = rng.uniform(0.1, spread) * r_c
        phi = rng.uniform(0, 2 * math.pi)
        pos[v] = (pos[p][0] + rho * math.cos(phi), pos[p][1] + rho * math.sin(phi))
    return Topology.from_parents(parents), pos


def chained_plans(
    k: int, seed: int, *, r_c: float, r_s: float, margin: float, n: int = 3
) -> tuple[Topology, dict[int, Point], list[dict[int, Point]]] | None:
    """A random swarm and TP3's destinations for ``n`` random targets in turn, each planned
    from the last; None when TP3 gives one up (a blend property test's running plans)."""
    topo, pos = random_swarm(k, seed, r_c=r_c, spread=0.9)
    rng = np.random.default_rng(seed)
    taus = [tuple(rng.uniform(-250, 250, 2)) for _ in range(n)]
    dests, at = [], pos
    try:
        for tau in taus:
            res = plan_target(topo, at, tau, {}, r_c=r_c, r_s=r_s, margin=margin)
            at = dict(res.result.destinations)
            dests.append(at)
    except PlannerError:
        return None
    return topo, pos, dests


def assert_plan_keeps_topology(topo: Topology, plan: MotionPlan, r_c: float) -> None:
    """Every edge within r_c at both ends of a ULMC plan, hence throughout (Theorem 4).

    Also samples the middle, which checks the convexity argument itself.
    """
    for s in (0.0, 0.25, 0.5, 0.75, 1.0):
        t = plan.t_dep + s * plan.t_move
        assert not topo.violations(plan.positions(t), r_c), f"edge broken at s={s}"


def assert_speeds(plan: MotionPlan, v_max: float) -> None:
    for u in plan.start:
        assert plan.speed(u) <= v_max * (1 + 1e-9)

"""The distributed protocol (sans-IO, simulated delivery) equals the centralised planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config import SwarmConfig
from agent.messages import Decision, Message, RoundStart, Tp3Done
from planner import PlannerError, TargetPlan, plan_target
from tests.planner.swarms import random_swarm

from .harness import Harness, swarm_config


def reference(cfg: SwarmConfig, start: RoundStart) -> TargetPlan:
    """The centralised planner's plan (KMA, TP3) for a round's inputs, obstacles included."""
    return plan_target(
        cfg.topology,
        {i: (x, y) for i, x, y in start.base},
        (start.tx, start.ty),
        {i: (x, y) for i, x, y in start.existing},
        r_c=cfg.r_c,
        r_s=cfg.r_cover,
        margin=cfg.margin_m,
        obstacles=cfg.obstacles,
    )


def check_round(cfg: SwarmConfig, published: list[Message], d: Decision) -> str:
    """Compare one decided round with planner.plan_target on the same inputs."""
    start = next(m for m in published if isinstance(m, RoundStart) and m.r == d.r)
    try:
        ref = reference(cfg, start)
    except PlannerError:
        assert d.outcome in ("given_up", "deferred"), d
        return "failed"
    assert start.root == ref.root  # the coordinator's election equals the planner's KMA
    done = next(m for m in published if isinstance(m, Tp3Done) and m.r == d.r)
    assert done.root == ref.root
    if d.outcome == "deferred":
        # Alg. 4 refused the fold; the plan computed is still the planner's
        return "deferred"
    assert d.outcome == "committed", d
    dests = {i: (x, y) for i, x, y in d.dests}
    for u, p in ref.result.destinations.items():
        assert math.dist(p, dests[u]) <= 1e-6, (u, p, dests[u])
    assert not cfg.topology.violations(dests, cfg.r_c)
    return "committed"


def fly_scenario(seed: int, k: int, m: int, *, drop: float) -> list[str]:
    topo, pos = random_swarm(k, seed, spread=0.9)
    margin = [0.0, 2.0, 5.0][seed % 3]
    cfg = swarm_config(topo, pos, margin=margin)
    h = Harness(cfg, seed, drop=drop)
    rng = np.random.default_rng(seed + 1)
    outcomes = []
    for i in range(m):
        n = len(h.decisions)  # a coordinator that is the root may decide within submit()
        reply = h.submit(*rng.uniform(-400, 400, 2))
        assert reply.accepted
        h.run_until(lambda n=n: len(h.decisions) > n, timeout_s=120)
        outcomes += [check_round(cfg, h.published, d) for d in h.decisions[n:]]
        if rng.random() < 0.6 or i == m - 1:
            h.settle()
    # every agent agrees on the final state
    finals = {u: p.dests for u, p in h.snaps().items()}
    assert all(f == finals[h.coordinator] for f in finals.values())
    return outcomes


@pytest.mark.parametrize("seed", range(50))
def test_distributed_equals_centralised(seed: int) -> None:
    k = 2 + seed % 24
    outcomes = fly_scenario(seed, k, 4, drop=0.0 if seed % 2 else 0.1)
    assert "committed" in outcomes or "deferred" in outcomes

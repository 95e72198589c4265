"""Distributed TP3 among obstacle circles equals the centralised planner, dest by dest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config import SwarmConfig
from agent.messages import Message, RoundStart, Tp3Done
from planner import PlannerError
from planner.tp3 import Obstacle
from tests.planner.swarms import random_swarm

from .harness import Harness, swarm_config
from .test_protocol_equivalence import reference


def circles(rng: np.random.Generator, pos: dict[int, tuple[float, float]]) -> list[Obstacle]:
    """3 to 6 random circles, none over a UAV's start (the config refuses that)."""
    out: list[Obstacle] = []
    while len(out) < rng.integers(3, 7):
        x, y = rng.uniform(-350, 350, 2)
        r = float(rng.uniform(8.0, 40.0))
        if all(math.dist((x, y), p) > r + 1.0 for p in pos.values()):
            out.append(Obstacle(float(x), float(y), r))
    return out


def check_tp3(cfg: SwarmConfig, published: list[Message], r: int) -> str:
    """The root's TP3 result for round ``r`` against planner.plan_target on the same inputs."""
    start = next(m for m in published if isinstance(m, RoundStart) and m.r == r)
    done = next((m for m in published if isinstance(m, Tp3Done) and m.r == r), None)
    try:
        ref = reference(cfg, start)
    except PlannerError:
        assert done is None or not done.ok, done
        return "failed"
    assert start.root == ref.root
    assert done is not None and done.ok and done.root == ref.root, done
    dests = {i: (x, y) for i, x, y in done.dests}
    for u, p in ref.result.destinations.items():
        assert math.dist(p, dests[u]) <= 1e-6, (u, p, dests[u])
    for u, p in dests.items():  # and none of them inside a circle
        assert all(math.dist(p, (o.x, o.y)) >= o.r - 1e-6 for o in cfg.obstacles), (u, p)
    return "planned"


@pytest.mark.parametrize("seed", range(20))
def test_distributed_tp3_equals_centralised_among_obstacles(seed: int) -> None:
    k = 2 + seed % 12
    topo, pos = random_swarm(k, seed, spread=0.9)
    rng = np.random.default_rng(seed + 100)
    obstacles = circles(rng, pos)
    cfg = swarm_config(
        topo,
        pos,
        margin=[0.0, 2.0, 5.0][seed % 3],
        obstacles=[{"x": o.x, "y": o.y, "r": o.r} for o in obstacles],
    )
    assert cfg.obstacles == tuple(obstacles)
    h = Harness(cfg, seed, drop=0.0 if seed % 2 else 0.1)
    outcomes = []
    for _ in range(4):
        n = len(h.decisions)
        assert h.submit(*rng.uniform(-400, 400, 2)).accepted
        h.run_until(lambda n=n: len(h.decisions) > n, timeout_s=120)
        rounds = {m.r for m in h.published if isinstance(m, RoundStart)}
        # (a route's later legs are decisions of no round: no TP3 to compare)
        outcomes += [check_tp3(cfg, h.published, d.r) for d in h.decisions[n:] if d.r in rounds]
        h.settle()
    assert "planned" in outcomes

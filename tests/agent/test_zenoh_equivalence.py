"""The protocol through real Zenoh sessions on loopback equals the centralised planner."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from agent.messages import Decision
from gcs.local import free_port_base
from tests.agent.zenoh_swarm import ZenohSwarm
from tests.conditions import wait_until
from tests.planner.swarms import random_swarm

from .harness import swarm_config
from .test_protocol_equivalence import check_round

pytestmark = [pytest.mark.live, pytest.mark.timeout(120)]


def heard(sw: ZenohSwarm, r: int) -> bool:
    """Whether the ground station has heard decision ``r`` (keeping what it heard)."""
    sw.drain_gcs()
    return any(isinstance(m, Decision) and m.r == r for m in sw.published)


@pytest.mark.parametrize(("seed", "k"), [(101, 5), (102, 8), (103, 12)])
def test_zenoh_rounds_equal_the_planner(seed: int, k: int) -> None:
    topo, pos = random_swarm(k, seed, spread=0.9)
    port = free_port_base(k, socket.SOCK_STREAM)
    cfg = swarm_config(topo, pos, margin=3.0, zenoh_base=port, name=f"zeq{seed}")
    rng = np.random.default_rng(seed)
    outcomes = []
    with ZenohSwarm(cfg) as sw:
        sw.ready()
        for _ in range(3):
            tid, _ = sw.submit(*rng.uniform(-300, 300, 2))
            d = sw.decision_for(tid, timeout_s=30)
            sw.all_committed(d.r, timeout_s=10)
            # the coordinator's round messages precede its decision on one session: once the
            # ground station has the decision, it has the round start and the election too
            wait_until(lambda r=d.r: heard(sw, r), 10, what=f"the ground station heard {d.r}")
            outcomes.append(check_round(cfg, sw.published, d))
        finals = [a.proto.snapshot().dests for a in sw.agents]
        assert all(f == finals[0] for f in finals)
    assert "committed" in outcomes

"""The protocol through real Zenoh sessions on loopback equals the centralised planner."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from benchmarks.zenoh_swarm import ZenohSwarm
from gcs.local import free_port_base
from tests.planner.swarms import random_swarm

from .harness import swarm_config
from .test_protocol_equivalence import check_round

pytestmark = pytest.mark.timeout(120)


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
            time.sleep(0.3)
            sw.drain_gcs()
            outcomes.append(check_round(cfg, sw.published, d))
        finals = [a.proto.committed.dests for a in sw.agents]
        assert all(f == finals[0] for f in finals)
    assert "committed" in outcomes

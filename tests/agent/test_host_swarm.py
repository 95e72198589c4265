"""System test of hosted agents: 5 UAVs in 2 `tpmp agent --ids` processes on the mock.

The swarm flies a target end to end with the ground truth checked; then one
hosted agent's autopilot dies (the mock vehicle is killed): that agent
leaves the swarm and ends, its process sibling and the other process fly on,
the ground station hears the end as the agent's event, and the next target
is covered by the rest, again within r_c in ground truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from planner import Topology

from .swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(500)]


def hosted(sw: Swarm, per_process: int) -> Swarm:
    """``sw`` with its agents in groups of ``per_process`` (gcs.local's hosting)."""
    sw.per_process = per_process
    return sw


def test_hosted_agents_fly_and_survive_one_agents_autopilot_dying(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    with hosted(Swarm(small_swarm(5, 5), tmp_path), 3) as sw:
        procs = sw.processes()
        assert len(procs) == 2 and sw.agents[0] is sw.agents[2] is not sw.agents[3]
        sw.wait(sw.ready, 120, "every agent in formation")
        reply = sw.submit(*rng.uniform(-120, 120, 2))
        assert reply.accepted, reply
        sw.wait(lambda: reply.target_id in sw.statuses("covered"), 180, "the first target")
        assert sw.truth.rate_hz() >= 10.0
        worst, _ = sw.longest_live_edge()
        assert worst <= sw.cfg.r_c, f"an edge reached {worst:.2f} m in ground truth"

        victim, sibling = 4, 3  # hosted together
        sw.fault(victim, "kill")
        sw.out[victim] = time.time()
        sw.wait(lambda: sw.switched(f"UAV {victim} left") is not None, 90, "the victim left")
        d = sw.switched(f"UAV {victim} left")
        assert d is not None and victim not in d.members
        assert len(Topology(d.members, d.edges)) == 4
        sw.wait(
            lambda: any(e.uav == victim for e in sw.events("agent_exited")),
            60,
            "the victim's end reported as its event",
        )
        assert all(p.poll() is None for p in procs), "no process went down with the agent"
        log = next(p for p in sw.logs if p.name == "agents3-4.log").read_text()
        assert f" uav{victim} tpmp.host ERROR UAV {victim}: the agent ended" in log
        assert f" uav{sibling} tpmp.agent INFO UAV {sibling} in formation" in log

        reply = sw.submit(*rng.uniform(-120, 120, 2))
        assert reply.accepted, reply
        sw.wait(lambda: reply.target_id in sw.statuses("covered"), 180, "the next target")
        assert all(p.poll() is None for p in procs)
        worst, when = sw.longest_live_edge()
        print(f"longest edge in force, ground truth: {worst:.2f} m (r_c {sw.cfg.r_c:g} m)")
        assert worst <= sw.cfg.r_c, f"an edge in force reached {worst:.2f} m at t={when:.1f}"

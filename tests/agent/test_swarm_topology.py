"""System tests of topology management (paper §5): real agents, `tpmp sitl` and `tpmp gcs`.

Two swarms of six, one per autopilot flavour. Every run ends with the ground
truth check: no edge of the topology in force — by the swarm's own decisions
and their switch times, without the UAVs taken out — ever longer than r_c.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.messages import Decision, KmaBid, Leaving, State
from experiments.scenario import Scenario, UavSpec
from planner import Topology
from tests.planner.swarms import random_swarm

from .swarm_proc import Swarm

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def six_uavs(seed: int) -> Scenario:
    topo, pos = random_swarm(6, seed, spread=0.85)
    return Scenario(
        50.0,
        70.0,
        8.0,
        tuple(UavSpec(u, round(pos[u][0], 2), round(pos[u][1], 2)) for u in topo.ids),
        topo.edges,
        (),
    )


def inner(sw: Swarm, avoid: set[int]) -> int:
    """A UAV with two or more Ẽ-neighbours, not in ``avoid``."""
    topo = sw.cfg.topology
    return next(u for u in sorted(topo.ids, reverse=True) if topo.degree(u) >= 2 and u not in avoid)


def fly_and_wait_mid_flight(sw: Swarm, x: float, y: float) -> int:
    """Submit a far target; return its id once its plan has flown a few seconds."""
    reply = sw.submit(x, y)
    assert reply.accepted, reply
    tid = reply.target_id

    def running() -> bool:
        d = next((m for m in sw.received if isinstance(m, Decision) and m.target_id == tid), None)
        return d is not None and d.outcome == "committed" and time.time() > d.t_dep + 3.0

    sw.wait(running, 90, f"target {tid}'s plan under way")
    return tid


def recovered(sw: Swarm, change: str, timeout_s: float) -> Decision:
    """Wait for the change to switch and every member's routes to follow it."""
    sw.wait(lambda: sw.switched(change) is not None, timeout_s, f"'{change}' switched")
    d = sw.switched(change)
    assert d is not None
    sw.wait(lambda: sw.routes_agree(d), 30, f"routes of version {d.version} everywhere")
    return d


def gcs(sw: Swarm, *args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", "gcs", "--swarm", str(sw.files.swarm), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def chain(members: list[int]) -> list[tuple[int, int]]:
    return list(itertools.pairwise(members))


def assert_ground_truth(sw: Swarm) -> None:
    worst, when = sw.longest_live_edge()
    print(f"longest edge in force, ground truth: {worst:.2f} m (r_c {sw.cfg.r_c:g} m)")
    assert worst <= sw.cfg.r_c, f"an edge in force reached {worst:.2f} m at t={when:.1f}"


def test_px4_kill_an_agent_then_a_reserve_joins_then_solver_reconfiguration(
    tmp_path: Path,
) -> None:
    reserve = UavSpec(6, 260.0, -260.0)
    with Swarm(six_uavs(21), tmp_path, reserves=(reserve,)) as sw:
        sw.wait(sw.ready, 120, "every member in formation")
        tid = fly_and_wait_mid_flight(sw, 260.0, 180.0)
        victim = inner(sw, {0})
        sw.kill_agent(victim)
        sw.out[victim] = time.time()
        sw.exits_ok.add(victim)
        d = recovered(sw, f"UAV {victim} left", 90)
        print(f"kill to recovered: {d.t_switch - sw.out[victim]:.1f} s ({d.reason})")
        assert victim not in d.members and len(Topology(d.members, d.edges)) == 5
        sw.wait(lambda: tid in sw.statuses("covered"), 120, "the target in flight covered")

        sw.start_agent(6, join=True)
        joined = recovered(sw, "UAV 6 joined", 180)
        assert 6 in joined.members
        reply = sw.submit(-150.0, -120.0)
        sw.wait(lambda: reply.target_id in sw.statuses("covered"), 150, "the next target")
        rounds = {
            m.r for m in sw.received if isinstance(m, Decision) and m.target_id == reply.target_id
        }
        assert any(isinstance(m, KmaBid) and m.uav == 6 and m.r in rounds for m in sw.received)

        topo = tmp_path / "chain.toml"
        topo.write_text(f"edges = {[list(e) for e in chain(sorted(joined.members))]}\n")
        out = gcs(sw, "reconfigure", "--topology", str(topo), "--method", "solver")
        assert out.returncode == 0, out.stdout + out.stderr
        rc = recovered(sw, "reconfiguration", 60)
        assert rc.edges == chain(sorted(joined.members))
        assert_ground_truth(sw)


def test_ardupilot_vehicle_dies_then_a_commanded_leave_then_shrink(tmp_path: Path) -> None:
    with Swarm(six_uavs(33), tmp_path, flavour="ardupilot") as sw:
        sw.wait(sw.ready, 120, "every member in formation")
        tid = fly_and_wait_mid_flight(sw, -240.0, 200.0)
        victim = inner(sw, {0})
        sw.fault(victim, "kill")
        sw.out[victim] = time.time()
        sw.exits_ok.add(victim)  # it leaves without its autopilot, then stops
        d = recovered(sw, f"UAV {victim} left", 90)
        note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == victim)
        assert note.reason == "autopilot"
        print(f"vehicle kill to recovered: {d.t_switch - sw.out[victim]:.1f} s ({d.reason})")
        sw.wait(lambda: tid in sw.statuses("covered"), 120, "the target in flight covered")

        leaver = next(u for u in sorted(d.members, reverse=True) if u != 0)
        sw.exits_ok.add(leaver)
        out = gcs(sw, "leave", str(leaver))
        assert out.returncode == 0, out.stdout + out.stderr
        assert "recovered" in out.stdout
        left = recovered(sw, f"UAV {leaver} left", 30)
        sw.wait(
            lambda: any(
                isinstance(m, State) and m.uav == leaver and m.mode == "RTL" for m in sw.received
            ),
            30,
            "the leaver on its way home",
        )

        topo = tmp_path / "chain.json"
        topo.write_text('{"edges": %s}' % [list(e) for e in chain(sorted(left.members))])
        out = gcs(sw, "reconfigure", "--topology", str(topo), "--method", "shrink")
        assert out.returncode == 0, out.stdout + out.stderr
        recovered(sw, "reconfiguration", 60)
        assert_ground_truth(sw)

"""System tests of topology management (paper §5): real agents, `tpmp sitl` and `tpmp gcs`.

Two swarms of six, one per autopilot flavour. Every run ends with the ground
truth check: no edge of the topology in force — by the swarm's own decisions
and their switch times, without the UAVs taken out — ever longer than r_c.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.messages import Decision, Leaving, State
from experiments.scenario import UavSpec
from planner import Topology

from .swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(900)]


def inner(topo: Topology, avoid: set[int]) -> int:
    """A UAV with two or more Ẽ-neighbours, not in ``avoid``."""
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


def stretched_chain(sw: Swarm, members: list[int]) -> list[tuple[int, int]]:
    """A path over ``members`` with an edge well over r_c where they stand: it needs motion."""
    here = {m.uav: (m.x, m.y) for m in sw.received if isinstance(m, State)}
    for order in itertools.permutations(sorted(members)):
        edges = [(min(a, b), max(a, b)) for a, b in itertools.pairwise(order)]
        if max(math.dist(here[a], here[b]) for a, b in edges) > sw.cfg.r_c + 10:
            return sorted(edges)
    raise AssertionError("every path over the members is feasible where they stand")


def reconfigure(sw: Swarm, members: list[int], method: str, path: Path) -> Decision:
    """`tpmp gcs reconfigure` to a stretched chain; the change must move the swarm."""
    edges = stretched_chain(sw, members)
    if path.suffix == ".json":
        path.write_text(json.dumps({"edges": edges}))
    else:
        path.write_text(f"edges = {[list(e) for e in edges]}\n")
    out = gcs(sw, "reconfigure", "--topology", str(path), "--method", method)
    assert out.returncode == 0, out.stdout + out.stderr
    rc = recovered(sw, "reconfiguration", 60)
    assert rc.change == f"reconfiguration ({method})" and rc.edges == edges
    assert rc.t_switch > rc.t_dep, "the swarm moved before the switch"
    print(f"{method}: {rc.reason}, {rc.t_switch - rc.t_dep:.1f} s of motion")
    return rc


def assert_ground_truth(sw: Swarm) -> None:
    worst, when = sw.longest_live_edge()
    print(f"longest edge in force, ground truth: {worst:.2f} m (r_c {sw.cfg.r_c:g} m)")
    assert worst <= sw.cfg.r_c, f"an edge in force reached {worst:.2f} m at t={when:.1f}"


def test_px4_kill_an_agent_then_a_reserve_joins_then_solver_reconfiguration(
    tmp_path: Path,
) -> None:
    reserve = UavSpec(6, 260.0, -260.0)
    with Swarm(small_swarm(6, 21), tmp_path, reserves=(reserve,)) as sw:
        sw.wait(sw.ready, 120, "every member in formation")
        tid = fly_and_wait_mid_flight(sw, 260.0, 180.0)
        victim = inner(sw.cfg.topology, {0})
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
        # UAV 6 planned in the round (every destination is in the decision) and flies it
        decided = [m for m in sw.received if isinstance(m, Decision) and m.r in rounds]
        assert decided and all(6 in {u for u, _, _ in m.dests} for m in decided)
        assert any(
            isinstance(m, State) and m.uav == 6 and m.epoch >= max(rounds) for m in sw.received
        )

        reconfigure(sw, joined.members, "solver", tmp_path / "chain.toml")
        assert_ground_truth(sw)


def test_ardupilot_shrink_then_a_vehicle_dies_a_commanded_leave_and_a_low_battery(
    tmp_path: Path,
) -> None:
    with Swarm(small_swarm(6, 37), tmp_path, flavour="ardupilot") as sw:
        sw.wait(sw.ready, 120, "every member in formation")
        rc = reconfigure(sw, list(sw.cfg.topology.ids), "shrink", tmp_path / "chain.json")
        tid = fly_and_wait_mid_flight(sw, -240.0, 200.0)
        victim = inner(Topology(rc.members, rc.edges), {0})
        sw.fault(victim, "kill")
        sw.out[victim] = time.time()
        sw.exits_ok.add(victim)  # it leaves without its autopilot, then stops
        d = recovered(sw, f"UAV {victim} left", 90)
        note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == victim)
        assert note.reason == "autopilot"
        print(f"vehicle kill to recovered: {d.t_switch - sw.out[victim]:.1f} s ({d.reason})")
        sw.wait(lambda: tid in sw.statuses("covered"), 120, "the target in flight covered")

        now = Topology(d.members, d.edges)
        leaver = next(u for u in sorted(d.members, reverse=True) if now.degree(u) >= 2)
        sw.exits_ok.add(leaver)
        out = gcs(sw, "leave", str(leaver))
        assert out.returncode == 0, out.stdout + out.stderr
        assert "recovered" in out.stdout
        left = recovered(sw, f"UAV {leaver} left", 30)
        print(f"commanded leave of UAV {leaver}: {left.reason}")
        sw.wait(
            lambda: any(
                isinstance(m, State) and m.uav == leaver and m.mode == "RTL" for m in sw.received
            ),
            30,
            "the leaver on its way home",
        )

        tired = next(u for u in sorted(left.members, reverse=True) if u != 0)
        sw.exits_ok.add(tired)
        sw.fault(tired, "low-battery")  # the autopilot's failsafe flies it home; it leaves
        recovered(sw, f"UAV {tired} left", 60)
        note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == tired)
        assert note.reason == "battery"
        assert_ground_truth(sw)

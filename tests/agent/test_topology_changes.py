"""Topology management in the flying protocol (paper §5), sans-IO on ideal airframes.

Every test flies the swarm through :class:`Harness` with ``fly=True`` and checks
at every 10 ms step that each live UAV's watched edges — the topology in force,
without lost or leaving UAVs — stay within r_c (:func:`watch`).
"""

from __future__ import annotations

import math

import pytest

from agent.messages import (
    Command,
    Decision,
    Event,
    JoinRequest,
    Leaving,
    Reconfigure,
    RoundStart,
    TargetStatus,
)
from agent.protocol import Phase
from planner import Point, Topology
from tests.planner.swarms import random_swarm

from .harness import Harness, swarm_config


def watch(h: Harness) -> None:
    """No edge of the topology in force (as each UAV watches it) is over r_c, ever."""
    for u, p in h.protos.items():
        if u in h.silent or not p.snapshot().member:
            continue
        here = h.position(u)
        for v in p.guarded_neighbors(h.now):
            d = math.dist(here, h.position(v))
            assert d <= h.cfg.r_c + 1e-6, f"t={h.now:.2f}: edge ({u}, {v}) is {d:.2f} m"


def flying(k: int, seed: int, **kw: object) -> Harness:
    topo, pos = random_swarm(k, seed, spread=0.85)
    return Harness(swarm_config(topo, pos, margin=2.0, **kw), seed=seed, check=watch, fly=True)


def live(h: Harness) -> list[int]:
    return [u for u in sorted(h.protos) if u not in h.silent and h.snap(u).member]


def recovered(h: Harness, version: int) -> bool:
    """Every live member is on ``version`` and past its switch."""
    snaps = [h.snap(u) for u in live(h)]
    return all(s.version == version and h.now >= s.t_switch for s in snaps)


def assert_consistent(h: Harness, gone: set[int]) -> Topology:
    """Every live agent holds the same tree, feasible where they stand, and its routes."""
    s0 = h.snap(live(h)[0])
    topo = Topology(s0.members, s0.edges)
    assert set(topo.ids) == set(h.cfg.topology.ids) - gone | (
        set(topo.ids) - set(h.cfg.topology.ids)
    )
    for u in live(h):
        s = h.snap(u)
        assert (s.members, s.edges, s.version) == (s0.members, s0.edges, s0.version)
        assert h.protos[u].routes(h.now).table == sorted(topo.routing_table(u).items())
    here = {u: h.position(u) for u in topo.ids}
    assert not topo.violations(here, h.cfg.r_c)
    return topo


def mid_flight(h: Harness, x: float, y: float) -> int:
    """Submit a target and run until the committed plan is a third of the way."""
    reply = h.submit(x, y)
    assert reply.accepted
    tid = reply.target_id
    h.run_until(lambda: any(d.target_id == tid and d.outcome == "committed" for d in h.decisions))
    d = next(d for d in h.decisions if d.target_id == tid)
    assert d.t_move > 1.0, "the target should make the swarm travel"
    h.run_until(lambda: h.now > d.t_dep + d.t_move / 3)
    return tid


def covered(h: Harness) -> set[int | None]:
    return {
        m.target_id for m in h.published if isinstance(m, TargetStatus) and m.status == "covered"
    }


@pytest.mark.parametrize("seed", [3, 5, 8])
def test_a_uav_lost_mid_flight_is_recovered_and_its_target_replanned(seed: int) -> None:
    h = flying(8, seed)
    tid = mid_flight(h, 250.0, 120.0)
    topo0 = h.cfg.topology
    inner = [u for u in topo0.ids if topo0.degree(u) >= 2 and u != h.coordinator]
    victim = inner[0]
    h.kill(victim)
    assert all(h.snap(u).held for u in live(h)), "everyone brakes"
    h.run_until(lambda: recovered(h, 1), 60)
    change = next(d for d in h.decisions if d.outcome == "topology")
    assert change.change == f"UAV {victim} left" and victim not in change.members
    new = assert_consistent(h, {victim})
    hub = max(topo0.neighbors(victim))
    assert all((min(a, hub), max(a, hub)) in new.edges for a in topo0.neighbors(victim) if a != hub)
    h.run_until(lambda: tid in covered(h), 120)  # the target in flight was planned again


def test_the_coordinator_lost_mid_flight_hands_over_and_recovers() -> None:
    h = flying(7, 4)
    tid = mid_flight(h, -200.0, 150.0)
    h.kill(0)
    h.run_until(lambda: recovered(h, 1), 60)
    assert_consistent(h, {0})
    assert h.coordinator == min(live(h))
    h.run_until(lambda: tid in covered(h), 120)


def test_a_commanded_leave_tells_the_neighbours_then_flies_home() -> None:
    h = flying(6, 2)
    topo0 = h.cfg.topology
    leaver = next(u for u in topo0.ids if topo0.degree(u) >= 2 and u != 0)
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="leave", uav=leaver), h.now))
    h.run_until(lambda: leaver in h.departed, 30)
    note = next(m for m in h.published if isinstance(m, Leaving))
    assert (note.uav, note.reason) == (leaver, "commanded")
    addresses = {u.id: u.address for u in h.cfg.uavs}
    assert note.neighbours == [(v, addresses[v]) for v in topo0.neighbors(leaver)]
    assert h.departed[leaver].fly_home and h.snap(leaver).phase == Phase.LEFT
    h.silent.add(leaver)  # it flies home; its edges are no longer anyone's
    h.run_until(lambda: recovered(h, 1), 60)
    assert_consistent(h, {leaver})
    tid = h.submit(120.0, -90.0).target_id  # and the smaller swarm goes on covering
    h.run_until(lambda: tid in covered(h), 60)


def test_a_commanded_leave_waits_for_the_running_plan() -> None:
    h = flying(6, 6)
    mid_flight(h, 200.0, 0.0)
    plan_end = h.snap(0).plan_end
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="leave", uav=3), h.now))
    h.run_until(lambda: any(isinstance(m, Leaving) for m in h.published), 60)
    assert h.now >= plan_end, "announced only once the plan had ended"


def test_a_low_battery_leaves_at_once_even_mid_flight() -> None:
    h = flying(6, 6)
    tid = mid_flight(h, 200.0, 0.0)
    plan_end = h.snap(0).plan_end
    h.battery[2] = h.cfg.battery_leave - 0.01  # the flight layer reports it with its position
    h.step()
    note = next(m for m in h.published if isinstance(m, Leaving))
    assert (note.uav, note.reason) == (2, "battery") and h.now < plan_end
    h.run_until(lambda: 2 in h.departed, 60)
    h.silent.add(2)
    h.run_until(lambda: recovered(h, 1), 60)
    assert_consistent(h, {2})
    h.run_until(lambda: tid in covered(h), 120)


def test_a_uav_without_its_autopilot_leaves_without_flying() -> None:
    """The link lost for `autopilot_fail_s`: the protocol's own timer makes it leave."""
    h = flying(6, 7)
    p = h.protos[4]
    h.handle(4, p.link_lost(h.now))
    h.run_until(lambda: 4 in h.departed, 30)
    assert not h.departed[4].fly_home
    note = next(m for m in h.published if isinstance(m, Leaving))
    assert note.reason == "autopilot"


def test_a_reserve_joins_as_a_leaf_and_bids_in_the_next_round() -> None:
    topo, pos = random_swarm(5, 9, spread=0.85)
    cfg = swarm_config(topo, pos, margin=2.0, reserves={9: (400.0, -300.0)})
    h = Harness(cfg, seed=9, check=watch, fly=True)
    joiner = h.start_joiner(9)
    assert joiner.snapshot().phase == Phase.JOINING and not joiner.snapshot().member
    h.run_until(lambda: joiner.snapshot().member, 120)
    change = next(d for d in h.decisions if d.outcome == "topology")
    assert change.change == "UAV 9 joined" and 9 in change.members
    h.run_until(lambda: recovered(h, 1))
    new = assert_consistent(h, set())
    assert new.degree(9) == 1, "a leaf"
    parent = new.neighbors(9)[0]
    assert math.dist(h.position(9), h.position(parent)) <= cfg.r_c - cfg.margin_m
    reply = h.submit(-150.0, 100.0)
    h.run_until(lambda: reply.target_id in covered(h), 60)
    start = next(
        m for m in h.published if isinstance(m, RoundStart) and m.target_id == reply.target_id
    )
    assert 9 in {i for i, _, _ in start.base}, "the joiner plans with the swarm"


def line_swarm() -> Harness:
    topo = Topology(range(4), [(0, 1), (1, 2), (2, 3)])
    pos: dict[int, Point] = {i: (60.0 * i, 0.0) for i in range(4)}
    return Harness(swarm_config(topo, pos, margin=2.0), seed=1, check=watch, fly=True)


def reconfigure(h: Harness, msg: Reconfigure) -> None:
    for u in h.protos:
        h.handle(u, h.protos[u].receive(msg, h.now))


@pytest.mark.parametrize("method", ["shrink", "solver"])
def test_reconfiguration_keeps_the_old_edges_until_the_switch_then_the_new(method: str) -> None:
    h = line_swarm()
    star = Topology(range(4), [(0, 1), (1, 2), (1, 3)])  # (1, 3) is 120 m now
    old = h.cfg.topology
    seen: list[tuple[float, float]] = []

    def both(hh: Harness) -> None:
        watch(hh)
        p = hh.snap(0)
        here = {u: hh.position(u) for u in hh.protos}
        topo = old if hh.now < p.t_switch or p.version == 0 else star
        worst = max(math.dist(here[a], here[b]) for a, b in topo.edges)
        seen.append((hh.now, worst))
        assert worst <= hh.cfg.r_c + 1e-6

    h.check = both
    reconfigure(h, Reconfigure(edges=list(star.edges), method=method))  # type: ignore[arg-type]
    h.run_until(lambda: recovered(h, 1), 30)
    d = next(d for d in h.decisions if d.outcome == "topology")
    assert d.change == f"reconfiguration ({method})" and d.edges == list(star.edges)
    assert_consistent(h, set())
    assert seen and max(w for _, w in seen) <= h.cfg.r_c


def test_reconfiguration_then_the_given_positions() -> None:
    h = line_swarm()
    star = Topology(range(4), [(0, 1), (1, 2), (1, 3)])
    goal = {0: (0.0, 0.0), 1: (50.0, 0.0), 2: (100.0, 0.0), 3: (50.0, 60.0)}
    reconfigure(
        h,
        Reconfigure(
            edges=list(star.edges), method="solver", positions=[(u, *p) for u, p in goal.items()]
        ),
    )
    h.run_until(lambda: recovered(h, 1), 30)
    h.run_until(lambda: all(math.dist(h.position(u), goal[u]) < 1e-6 for u in goal), 60)
    assert_consistent(h, set())


@pytest.mark.parametrize(
    ("edges", "positions", "why"),
    [
        ([(0, 1), (1, 2), (2, 0)], [], "not a tree"),
        ([(0, 1), (1, 2), (2, 7)], [], "not a tree"),
        ([(0, 1), (1, 2), (1, 3)], [(0, 0.0, 0.0), (1, 0.0, 0.0)], "every UAV"),
        (
            [(0, 1), (1, 2), (1, 3)],
            [(0, 0.0, 0.0), (1, 0.0, 0.0), (2, 0.0, 0.0), (3, 9e3, 0.0)],
            "outside",
        ),
        (
            [(0, 1), (1, 2), (1, 3)],
            [(0, 0.0, 0.0), (1, 0.0, 0.0), (2, 0.0, 0.0), (3, 90.0, 0.0)],
            "edge (1, 3)",
        ),
    ],
)
def test_bad_reconfigurations_are_refused_and_nothing_changes(
    edges: list[tuple[int, int]], positions: list[tuple[int, float, float]], why: str
) -> None:
    h = line_swarm()
    reconfigure(h, Reconfigure(edges=edges, positions=positions))
    for _ in range(100):
        h.step()
    refusals = [m for m in h.published if isinstance(m, Event) and m.code == "reconfigure_refused"]
    assert len(refusals) == 1 and why in refusals[0].text, refusals
    assert all(p.version == 0 for p in h.snaps().values())
    assert not [d for d in h.decisions if isinstance(d, Decision)]


def test_the_coordinator_leaves_by_command_and_hands_over() -> None:
    h = flying(6, 12)
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="leave", uav=0), h.now))
    h.run_until(lambda: 0 in h.departed, 30)
    assert not h.snap(0).is_coordinator
    h.silent.add(0)
    h.run_until(lambda: recovered(h, 1), 60)
    assert_consistent(h, {0})
    assert h.coordinator == 1 and h.snap(1).is_coordinator
    tid = h.submit(100.0, 100.0).target_id
    h.run_until(lambda: tid in covered(h), 60)


@pytest.mark.parametrize("which", ["highest id", "lowest id (the coordinator's)"])
def test_a_uav_that_left_comes_back_with_join(which: str) -> None:
    """Also the lowest id: a joiner is no member, so it never takes itself for the coordinator
    (it would refuse the real coordinator's decisions and never learn where the swarm is)."""
    h = flying(5, 13)
    leaver = max(h.protos) if which == "highest id" else min(h.protos)
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="leave", uav=leaver), h.now))
    h.run_until(lambda: leaver in h.departed, 30)
    h.run_until(lambda: recovered(h, 1), 60)
    again = h.start_joiner(leaver)  # a new agent process for the same airframe
    h.run_until(lambda: again.snapshot().member and recovered(h, 2), 120)
    change = next(d for d in h.decisions if d.version == 2)
    assert change.change == f"UAV {leaver} joined"
    assert_consistent(h, set())


def test_a_joiner_that_dies_before_it_is_admitted_is_forgotten() -> None:
    topo, pos = random_swarm(4, 14, spread=0.85)
    cfg = swarm_config(topo, pos, margin=2.0, reserves={7: (60.0, -60.0)})
    h = Harness(cfg, seed=14, check=watch, fly=True)
    coordinator = h.protos[0]
    ask = JoinRequest(t=h.now, uav=7, x=pos[0][0] + 20.0, y=pos[0][1])
    coordinator.receive(ask, h.now)
    assert 7 not in coordinator.snapshot().join_requests, "no token, no admission"
    h.handle(0, coordinator.peer_alive(7, h.now))
    coordinator.receive(ask, h.now)
    assert 7 in coordinator.snapshot().join_requests
    h.handle(0, coordinator.peer_lost(7, h.now))
    assert 7 not in coordinator.snapshot().join_requests
    for _ in range(300):
        h.step()
    assert all(p.version == 0 for p in h.snaps().values())


def first_recovery(seed: int) -> tuple[Harness, int, Decision] | None:
    """A swarm of nine that loses a UAV of degree 3, if its recovery has to move."""
    h = flying(9, seed)
    topo0 = h.cfg.topology
    inner = [u for u in topo0.ids if topo0.degree(u) >= 3 and u != 0]
    if not inner:
        return None
    h.kill(inner[0])
    h.run_until(lambda: any(d.outcome == "topology" for d in h.decisions), 30)
    d = next(d for d in h.decisions if d.outcome == "topology")
    return (h, inner[0], d) if d.t_move > 0.5 else None


def test_a_second_loss_during_a_recovery_move_completes_it_first() -> None:
    """The new edges come into force only where the move ends, even when a hold cuts it short."""
    found = next(filter(None, map(first_recovery, range(20, 60))), None)
    assert found is not None, "no swarm among the seeds needs a recovery move"
    h, first, d = found
    topo0 = h.cfg.topology
    h.run_until(lambda: h.now > d.t_dep + 0.3 * d.t_move)
    second = next(u for u in live(h) if u != h.coordinator and u not in topo0.neighbors(first))
    h.kill(second)
    assert all(h.snap(u).interrupted for u in live(h))
    h.run_until(lambda: recovered(h, 3), 90)
    changes = [d.change for d in h.decisions if d.outcome == "topology"]
    assert changes == [f"UAV {first} left", f"UAV {first} left (completed)", f"UAV {second} left"]
    assert_consistent(h, {first, second})

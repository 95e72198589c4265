"""Issue 15 §2, agent side: no UAV's motion ever enters an obstacle circle (sans-IO harness).

A target behind a circle is reached by a route, one decision per leg, every
UAV's ideal position outside the circle at every step and every Ẽ edge
within r_c; a target behind a closed wall is given up with the planner's
reason; a forged decision through a circle is refused by every agent; a
blend that would cut into a circle is not flown; a topology move that is
not clear is held with a reason.
"""

from __future__ import annotations

import itertools
import math

from agent.messages import Decision, Event, TargetStatus
from agent.protocol.decisions import legs_problem, problem
from agent.protocol.view import xy
from planner import Topology
from planner.tp3 import Obstacle

from .harness import Harness, swarm_config

V_MAX = 12.0
A_MAX = 2.0
MARGIN_M = 5.0
AREA = [[-500.0, -500.0], [500.0, -500.0], [500.0, 500.0], [-500.0, 500.0]]


def harness(obstacles: list[Obstacle], *, k: int = 3, gap: float = 40.0, **kw: object) -> Harness:
    """A chain of ``k`` UAVs along x, ``gap`` apart, among ``obstacles``; every step checked."""
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (gap * i, 0.0) for i in range(k)}
    cfg = swarm_config(
        topo,
        pos,
        margin=MARGIN_M,
        v_max=V_MAX,
        a_max=A_MAX,
        area=AREA,
        obstacles=[{"x": o.x, "y": o.y, "r": o.r} for o in obstacles],
        **kw,
    )
    return Harness(cfg, seed=3, fly=True, check=clear_and_linked)


def clear_and_linked(h: Harness) -> None:
    """Every UAV outside every circle, every Ẽ edge within r_c, at this step."""
    at = {u: h.position(u) for u in h.protos}
    for u, p in at.items():
        for k, o in enumerate(h.cfg.obstacles):
            assert math.dist(p, (o.x, o.y)) >= o.r - 1e-6, f"t={h.now:.2f}: UAV {u} in {k}"
    for a, b in h.cfg.topology.edges:
        assert math.dist(at[a], at[b]) <= h.cfg.r_c + 1e-6, f"t={h.now:.2f}: edge ({a}, {b})"


def status(h: Harness, tid: int, what: str) -> TargetStatus | None:
    return next(
        (
            m
            for m in h.published
            if isinstance(m, TargetStatus) and m.target_id == tid and m.status == what
        ),
        None,
    )


def events(h: Harness, code: str) -> list[Event]:
    return [m for m in h.published if isinstance(m, Event) and m.code == code]


def test_a_target_behind_a_circle_is_reached_by_a_route_of_clear_legs() -> None:
    wall = Obstacle(40.0, 180.0, 45.0)
    h = harness([wall])
    reply = h.submit(40.0, 420.0)
    h.run_until(lambda: status(h, reply.target_id, "covered") is not None, timeout_s=240)
    legs = [d for d in h.decisions if d.target_id == reply.target_id]
    assert len(legs) >= 3, [d.reason for d in legs]
    first, last = legs[0], legs[-1]
    assert first.outcome == "deferred" and "routing around the obstacles: leg 1 of" in first.reason
    assert "crosses obstacle 0" in first.reason
    assert all(d.outcome == "deferred" for d in legs[:-1]) and last.outcome == "committed"
    assert all(d.t_brake == 0 and d.blend_s == 0 for d in legs)  # each leg from rest
    for d in legs:  # every leg straight and clear, each from where the one before ended
        assert legs_problem(h.cfg, xy(d.starts), xy(d.dests)) is None
    for a, b in itertools.pairwise(legs):
        assert all(math.dist(xy(a.dests)[u], xy(b.starts)[u]) < 1e-9 for u in h.protos)
    # the straight way was not: TP3's destinations lie behind the circle
    assert legs_problem(h.cfg, xy(first.starts), xy(last.dests)) is not None
    assert events(h, "routed") and not events(h, "decision_refused")
    covered_by = min(h.protos, key=lambda u: math.dist(h.position(u), (40.0, 420.0)))
    assert math.dist(h.position(covered_by), (40.0, 420.0)) <= h.cfg.r_s


def test_a_target_behind_a_closed_wall_is_given_up_with_the_reason() -> None:
    # circles 20 m apart with r = 12 m from fence to fence: TP3 places UAVs on both sides
    # (a destination may lie beyond a thin wall), but no leg may cross it and none goes round
    wall = [Obstacle(x, 200.0, 12.0) for x in range(-500, 501, 20)]
    h = harness(wall)
    reply = h.submit(40.0, 400.0)
    h.run_until(lambda: status(h, reply.target_id, "given_up") is not None, timeout_s=60)
    st = status(h, reply.target_id, "given_up")
    assert st is not None and "no clear path around the obstacles" in st.reason, st
    d = h.decisions[-1]
    assert d.outcome == "given_up" and "no clear path around the obstacles" in d.reason
    assert any("no clear path" in e.text for e in events(h, "given_up"))
    # nobody moved
    assert all(math.dist(h.position(u), h.cfg.formation[u]) < 1e-6 for u in h.protos)


def test_a_forged_decision_through_a_circle_is_refused_by_every_agent() -> None:
    h = harness([Obstacle(40.0, 150.0, 30.0)])
    coord = h.protos[h.coordinator]
    c = coord.committed
    dests = {u: (p[0], p[1] + 300.0) for u, p in c.dests.items()}  # straight through it
    assert not h.cfg.topology.violations(dests, h.cfg.r_c - MARGIN_M)
    m = Decision(
        r=c.r + 5,
        outcome="committed",
        target_id=-1,
        t_dep=h.now + 1.0,
        t_move=300.0 / V_MAX,
        starts=sorted((u, *p) for u, p in c.dests.items()),
        dests=sorted((u, *p) for u, p in dests.items()),
        plan_targets=[],
        waiting=[],
    )
    for p in h.protos.values():
        why = problem(p, m, h.now)
        assert why is not None and "UAV 1's leg" in why and "crosses obstacle 0" in why, why
    h.inject(m, sender=h.coordinator, to=[u for u in h.protos if u != h.coordinator])
    h.run_until(lambda: len(events(h, "decision_refused")) >= len(h.protos) - 1, timeout_s=2)
    for _ in range(300):
        h.step()  # nobody flies it (the check callback sees every step)
    assert all(p.committed.r < m.r for p in h.protos.values())


def test_the_same_decision_without_the_circle_passes() -> None:
    """The refusal above is the circle's doing: without it the forged plan is a sound one."""
    h = harness([])
    c = h.protos[0].committed
    dests = {u: (p[0], p[1] + 300.0) for u, p in c.dests.items()}
    m = Decision(
        r=c.r + 5,
        outcome="committed",
        target_id=-1,
        t_dep=h.now + 1.0,
        t_move=300.0 / V_MAX,
        starts=sorted((u, *p) for u, p in c.dests.items()),
        dests=sorted((u, *p) for u, p in dests.items()),
        plan_targets=[],
        waiting=[],
    )
    assert all(problem(p, m, h.now) is None for p in h.protos.values())

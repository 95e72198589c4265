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

import msgspec
import pytest

from agent.messages import Decision, Event, TargetStatus
from agent.protocol.checks import fence, legs_problem, problem
from agent.protocol.decisions import blend_of
from agent.protocol.motions import ROUTE_CLEARANCE_M
from agent.protocol.records import xy
from planner import Topology
from planner.tp3 import Obstacle

from .harness import Harness, swarm_config

V_MAX = 12.0
A_MAX = 2.0
MARGIN_M = 5.0
AREA = [[-500.0, -500.0], [500.0, -500.0], [500.0, 500.0], [-500.0, 500.0]]


def harness(
    obstacles: list[Obstacle],
    *,
    k: int = 3,
    gap: float = 40.0,
    seed: int = 3,
    fly: bool = True,
    area: list[list[float]] | None = AREA,
    start: float = 1000.0,
    **kw: object,
) -> Harness:
    """A chain of ``k`` UAVs along x, ``gap`` apart, among ``obstacles``; every step checked.

    ``area`` None keeps the harness's default (10 km square) operating area.
    """
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (gap * i, 0.0) for i in range(k)}
    if area is not None:
        kw["area"] = area
    cfg = swarm_config(
        topo,
        pos,
        margin=MARGIN_M,
        v_max=V_MAX,
        a_max=A_MAX,
        obstacles=[{"x": o.x, "y": o.y, "r": o.r} for o in obstacles],
        **kw,
    )
    return Harness(cfg, seed=seed, fly=fly, check=clear_and_linked, start=start)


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
        for u, a in xy(d.starts).items():  # with ROUTE_CLEARANCE_M to spare
            off = _to_segment((wall.x, wall.y), a, xy(d.dests)[u])
            assert off >= wall.r + ROUTE_CLEARANCE_M - 1e-6, (d.r, u, off)
    for a, b in itertools.pairwise(legs):
        assert all(math.dist(xy(a.dests)[u], xy(b.starts)[u]) < 1e-9 for u in h.protos)
    # the straight way was not: TP3's destinations lie behind the circle
    assert legs_problem(h.cfg, xy(first.starts), xy(last.dests)) is not None
    assert events(h, "routed") and not events(h, "decision_refused")
    covered_by = min(h.protos, key=lambda u: math.dist(h.position(u), (40.0, 420.0)))
    assert math.dist(h.position(covered_by), (40.0, 420.0)) <= h.cfg.r_s


@pytest.mark.parametrize("start", [1000.0, 1.7e9])
def test_a_target_behind_a_closed_wall_is_given_up_with_the_reason(start: float) -> None:
    # circles 20 m apart with r = 12 m from fence to fence: TP3 places UAVs on both sides
    # (a destination may lie beyond a thin wall), but no leg may cross it and none goes round.
    # On the epoch's clock too: the decision repeats the swarm's initial plan, "departed" at
    # 0 s (it was withheld as departing "more than an hour away", then given up as withheld)
    wall = [Obstacle(x, 200.0, 12.0) for x in range(-500, 501, 20)]
    h = harness(wall, start=start)
    reply = h.submit(40.0, 400.0)
    h.run_until(lambda: status(h, reply.target_id, "given_up") is not None, timeout_s=60)
    st = status(h, reply.target_id, "given_up")
    assert st is not None and "no clear path around the obstacles" in st.reason, st
    d = h.decisions[-1]
    assert d.outcome == "given_up" and "no clear path around the obstacles" in d.reason
    assert any("no clear path" in e.text for e in events(h, "given_up"))
    assert not events(h, "decision_withheld") and not events(h, "decision_refused")
    # nobody moved
    assert all(math.dist(h.position(u), h.cfg.formation[u]) < 1e-6 for u in h.protos)


def forged_north(h: Harness) -> Decision:
    """A committed decision, not the coordinator's, flying the formation 300 m north."""
    c = h.snap(h.coordinator)
    here = dict(xy(c.dests))
    dests = {u: (p[0], p[1] + 300.0) for u, p in here.items()}
    return Decision(
        r=c.committed_r + 5,
        outcome="committed",
        target_id=-1,
        t_dep=h.now + 1.0,
        t_move=300.0 / V_MAX,
        starts=sorted((u, *p) for u, p in here.items()),
        dests=sorted((u, *p) for u, p in dests.items()),
        plan_targets=[],
        waiting=[],
    )


def test_a_forged_decision_through_a_circle_is_refused_by_every_agent() -> None:
    h = harness([Obstacle(40.0, 150.0, 30.0)])
    m = forged_north(h)  # straight through it
    assert not h.cfg.topology.violations(dict(xy(m.dests)), h.cfg.r_c - MARGIN_M)
    for p in h.protos.values():
        why = problem(p.view, m, h.now)
        assert why is not None and "UAV 1's leg" in why and "crosses obstacle 0" in why, why
    h.inject(m, sender=h.coordinator, to=[u for u in h.protos if u != h.coordinator])
    h.run_until(lambda: len(events(h, "decision_refused")) >= len(h.protos) - 1, timeout_s=2)
    for _ in range(300):
        h.step()  # nobody flies it (the check callback sees every step)
    assert all(p.committed_r < m.r for p in h.snaps().values())


def test_the_same_decision_without_the_circle_passes() -> None:
    """The refusal above is the circle's doing: without it the forged plan is a sound one."""
    h = harness([])
    m = forged_north(h)
    assert all(problem(p.view, m, h.now) is None for p in h.protos.values())


def _to_segment(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    dd = dx * dx + dy * dy
    s = 0.0 if dd == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / dd))
    return math.dist(p, (a[0] + s * dx, a[1] + s * dy))


def _blend_line(obstacles: list[Obstacle]) -> Harness:
    """test_blend_protocol's chain of five, 60 m apart, blending, among ``obstacles``."""
    return harness(obstacles, k=5, gap=60.0, seed=1, fly=False, area=None, blend=True)


def _fold(h: Harness) -> tuple[Decision, Decision]:
    h.submit(600.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    first = h.decisions[-1]
    while h.now < first.t_dep + 6.0:
        h.step()
    h.submit(560.0, -50.0)
    h.run_until(lambda: len(h.decisions) > 1, timeout_s=10)
    return first, h.decisions[-1]


def test_a_blend_that_would_cut_into_a_circle_is_not_flown() -> None:
    first, second = _fold(_blend_line([]))
    blend = blend_of(second, v_max=V_MAX, a_max=A_MAX)
    assert blend is not None
    # the point of the blended paths farthest from both straight legs (the old and the new)
    best = (0.0, (0.0, 0.0))
    for k in range(201):
        t = blend.t0 + blend.duration_s * k / 200
        for u in blend.ids:
            p = blend.setpoint(u, t)[0]
            off = min(
                _to_segment(p, xy(d.starts)[v], xy(d.dests)[v])
                for d in (first, second)
                for v in blend.ids
            )
            best = max(best, (off, p))
    off, p = best
    assert off >= 1.5, f"the blend stays within {off:.2f} m of the straight legs"
    circle = Obstacle(p[0], p[1], off - 0.3)  # 0.3 m clear of every straight leg
    h = _blend_line([circle])
    first2, d = _fold(h)
    assert (first2.dests, first2.starts) == (first.dests, first.starts)  # the same first plan
    assert d.blend_s == 0 and not d.blend_from, "the blend into the circle was not flown"
    if d.outcome == "committed":  # braked along the running leg, then straight from the stop
        assert d.t_brake > 0
        braked = events(h, "braked_transition")
        assert braked and "cuts into an obstacle" in braked[-1].text, braked
    else:
        assert d.outcome == "deferred" and "crosses obstacle 0" in d.reason, d
    for _ in range(3000):  # fly on: the check callback sees every step
        h.step()
    assert not events(h, "decision_refused")


def test_a_recovery_move_through_a_circle_is_held_with_the_reason() -> None:
    # 0 -- 1 -- 2 round a circle; with 1 lost, Alg. 5 pulls 0 and 2 towards 1, into it
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos = {0: (0.0, 0.0), 1: (50.0, 40.0), 2: (100.0, 0.0)}
    cfg = swarm_config(
        topo,
        pos,
        margin=MARGIN_M,
        v_max=V_MAX,
        a_max=A_MAX,
        obstacles=[{"x": 50.0, "y": 0.0, "r": 38.0}],
    )
    h = Harness(cfg, seed=2, fly=True, check=clear_and_linked)
    h.kill(1)
    h.run_until(lambda: bool(events(h, "change_blocked")), timeout_s=30)
    text = events(h, "change_blocked")[0].text
    assert "UAV 1 left: not flown" in text and "crosses obstacle 0" in text, text
    for _ in range(700):  # it stays held: no topology decision, nobody moves
        h.step()
    assert not [d for d in h.decisions if d.outcome == "topology"]
    assert all(math.dist(h.position(u), pos[u]) < 1e-6 for u in (0, 2))


def test_a_forged_last_leg_that_ends_the_route_elsewhere_is_refused() -> None:
    h = harness([Obstacle(40.0, 180.0, 45.0)])
    reply = h.submit(40.0, 420.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    first = h.decisions[0]
    assert first.outcome == "deferred" and "leg 1 of" in first.reason
    h.run_until(lambda: all(p.committed_r == first.r for p in h.snaps().values()), timeout_s=2)
    while h.now < first.t_dep + first.t_move + 4.0:  # leg 1 flown, the rest not yet decided
        h.step()
    assert all(p.committed_r == first.r for p in h.snaps().values()), "leg 2 not decided yet"
    here = xy(first.dests)
    # a "last leg" for the target that leaves everyone where leg 1 ended: clear, keeps Ẽ
    forged = msgspec.structs.replace(
        first,
        r=first.r + 50,
        outcome="committed",
        t_dep=h.now + 1.0,
        t_move=0.0,
        starts=sorted((u, *p) for u, p in here.items()),
        plan_targets=[(reply.target_id, 40.0, 420.0)],
        waiting=[],
        reason="",
    )
    others = [u for u in h.protos if u != h.coordinator]
    for u in others:
        why = problem(h.protos[u].view, forged, h.now)
        assert why is None, why  # every check but the route's end passes
    h.inject(forged, sender=h.coordinator, to=others)
    h.run_until(lambda: len(events(h, "decision_refused")) >= len(others), timeout_s=2)
    texts = [e.text for e in events(h, "decision_refused")]
    assert all("its route ends UAV" in t and "its TP3 at" in t for t in texts), texts


def test_legs_keep_inside_a_non_convex_area_and_a_convex_one_needs_no_check() -> None:
    topo = Topology(range(2), [(0, 1)])
    pos = {0: (0.0, 0.0), 1: (40.0, 0.0)}
    ell = [[-100.0, -100.0], [500.0, -100.0], [500.0, 100.0], [100.0, 100.0], [100.0, 500.0]]
    ell.append([-100.0, 500.0])
    cfg = swarm_config(topo, pos, area=ell)
    assert fence(cfg) == tuple(map(tuple, ell))
    assert fence(swarm_config(topo, pos, area=AREA)) is None
    # from the top arm to the right arm, straight across the missing corner
    why = legs_problem(cfg, {0: (0.0, 400.0), 1: (40.0, 400.0)}, {0: (400.0, 0.0), 1: (440.0, 0.0)})
    assert why is not None and "UAV 0's leg" in why and "leaves the operating area" in why, why
    assert legs_problem(cfg, pos, {0: (0.0, 300.0), 1: (40.0, 300.0)}) is None

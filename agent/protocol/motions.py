"""The motion into a new plan: a blend or braking (:func:`switch`), and routes around obstacles.

No motion is decided whose legs, or whose blend, enter an obstacle circle or
leave the fence (issue 15 §2; :func:`.decisions.legs_problem`,
:func:`.decisions.blend_problem`). A blend that would is replaced by braking
along the running leg, as `tpmp plan` does. A plan from
rest whose straight legs are not clear becomes a route
(:func:`planner.obstacles.route`: configurations joined by clear legs that
keep Ẽ). The coordinator decides its first leg in the round's decision
(``deferred``: the target still waits) and each further leg when the one
before has ended (:func:`next_leg`); the last carries the target
(``committed``). Every leg is a plain ULMC course from rest, which every
agent checks as any decision, so Theorem 4 holds leg by leg. A plan that
would need a route while the swarm moves waits for it to stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from agent.messages import MAX_STAGES, Decision, RoundStart
from agent.protocol.decisions import blend_problem, build, grown, stages
from agent.protocol.topology import TopologyChanges
from planner import PlannerError, Point
from planner.blend import Blend, Course, transition
from planner.obstacles import route
from planner.ulmc import Braked

__all__ = ["BLEND_CLEARANCE_M", "ROUTE_CLEARANCE_M", "RouteLegs", "first_leg", "next_leg", "switch"]

ROUTE_CLEARANCE_M = 2.0
"""A route is planned around circles grown by this much where one exists (room for the
airframes' tracking), else around the circles themselves."""

BLEND_CLEARANCE_M = 0.05
"""The coordinator keeps its blends this much farther from each circle than every agent's
check asks (which rebuilds the blend from the wire), so that rounding never splits them."""


def _t_move(c: Course) -> float:
    """The move time at ``v_max`` of a course's longest leg (what a decision carries)."""
    p = c.profile
    base = p.base if isinstance(p, Braked) else p
    return base.length / base.v


def switch(
    view: TopologyChanges, dests: dict[int, Point], t_go: float
) -> tuple[dict[int, Point], float, float, float, Blend | None, str]:
    """How the running plan becomes the one to ``dests`` from ``t_go``.

    Returns ``(starts, t_dep, t_move, t_brake, blend, why)``: a blend
    (``blend`` set, departing at ``t_go``), or braking from ``t_brake``
    then departing from rest at ``t_dep`` (``why`` says why). A blend in
    its window cannot brake along a line: when no blend fits (or blends would
    nest deeper than the wire carries), the switch waits for the window's
    end, where the motion is a straight course. A blend that would cut into
    an obstacle brakes there too.

    Raises
    ------
    PlannerError
        When the running motion and ``dests`` name different UAVs.
    """
    c = view.committed
    v, a = view.cfg.v_max, view.cfg.a_max
    t0 = t_go
    tr = transition(c.motion, dests, t0, v_max=v, a_max=a)
    if tr is None or (isinstance(tr.motion, Blend) and len(stages(tr.motion.old)) > MAX_STAGES):
        t0 = max(t_go, c.blend_end)
        tr = transition(c.motion, dests, t0, v_max=v, a_max=a)
    assert tr is not None  # at the window's end the motion is a course, which can brake
    m = tr.motion
    cut = blend_problem(view.cfg, m, grow_m=BLEND_CLEARANCE_M) if isinstance(m, Blend) else None
    if cut is not None:
        t0 = max(t_go, c.t_dep, c.blend_end)
        stop = c.braked(t0)  # along the running leg: clear, as it was decided
        t_dep = stop.profile.t_end
        starts = {u: stop.position(u, t_dep) for u in view.topo.ids}
        t_move = max(math.dist(starts[u], dests[u]) for u in dests) / v
        return starts, t_dep, t_move, t0, None, cut
    if tr.then is not None:
        then = tr.then
        return dict(then.start), then.profile.t_dep, _t_move(then), t0, None, tr.reason
    if isinstance(m, Blend):
        return dict(m.new.start), m.t0, _t_move(m.new), 0.0, m, ""
    return dict(m.start), t0, _t_move(m), 0.0, None, ""  # at rest: no blend needed


@dataclass(frozen=True, slots=True)
class RouteLegs:
    """The legs of a route still to fly for target ``target_id`` after decision ``r``'s.

    The coordinator's own memory. A successor coordinator, which does not
    have it, plans the waiting target again from where the swarm stands.
    """

    target_id: int
    r: int
    legs: tuple[dict[int, Point], ...]
    n: int
    """How many legs the whole route has."""


def first_leg(
    view: TopologyChanges,
    start: RoundStart,
    starts: dict[int, Point],
    dests: dict[int, Point],
    t_dep: float,
    why: str,
) -> tuple[Decision, RouteLegs]:
    """Round ``start``'s decision flying a route's first leg from rest, and the legs after it.

    Raises
    ------
    PlannerError
        No clear route (:class:`planner.obstacles.NoPathError` says why).
    """
    cfg = view.cfg
    try:  # with room to spare; TP3's destinations may touch a circle, though
        configs = route(
            view.topo,
            starts,
            dests,
            obstacles=grown(cfg, ROUTE_CLEARANCE_M),
            fence=cfg.area,
            r_link=cfg.r_c,
        )
    except PlannerError:
        configs = route(
            view.topo, starts, dests, obstacles=cfg.obstacles, fence=cfg.area, r_link=cfg.r_c
        )
    legs = tuple(configs[1:])
    first = legs[0]
    t_move = max(math.dist(starts[u], first[u]) for u in first) / view.cfg.v_max
    tid = start.target_id
    d = build(
        view,
        start.r,
        "deferred",
        tid,
        move=(starts, first, t_dep, t_move),
        plan_targets={},
        waiting=[(tid, start.tx, start.ty), *(w for w in view.committed.waiting if w[0] != tid)],
        reason=f"routing around the obstacles: leg 1 of {len(legs)} ({why})",
    )
    return d, RouteLegs(tid, d.r, legs[1:], len(legs))


def next_leg(
    view: TopologyChanges, rt: RouteLegs, now: float
) -> tuple[Decision, RouteLegs | None] | None:
    """The decision flying route ``rt``'s next leg from where the last one ended, and the rest.

    None when the route has nothing left to do (its target is no longer
    waiting). The last leg's decision is ``committed`` with the target.
    """
    c = view.committed
    w = next((w for w in c.waiting if w[0] == rt.target_id), None)
    if w is None or rt.target_id in view.final or not rt.legs:
        return None
    nxt, rest = rt.legs[0], rt.legs[1:]
    starts = {u: c.position(u, now) for u in view.topo.ids}
    _, t_dep, t_move = view.move_times(now, starts, nxt)
    d = build(
        view,
        view.new_round(),
        "deferred" if rest else "committed",
        rt.target_id,
        move=(starts, nxt, t_dep, t_move),
        plan_targets={} if rest else {rt.target_id: (w[1], w[2])},
        waiting=list(c.waiting) if rest else [v for v in c.waiting if v[0] != rt.target_id],
        reason=f"routing around the obstacles: leg {rt.n - len(rest)} of {rt.n}",
    )
    return d, (replace(rt, r=d.r, legs=rest) if rest else None)

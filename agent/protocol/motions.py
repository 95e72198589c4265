"""The motion into a new plan: a blend or braking (:func:`switch`), and routes around obstacles.

No motion is decided whose legs, or whose blend, enter an obstacle circle or
leave the fence (issue 15 §2; :func:`.checks.legs_problem`,
:func:`.checks.blend_problem`). A blend that would is replaced by braking
along the running leg, as `tpmp plan` does. A plan from
rest whose straight legs are not clear becomes a route
(:func:`planner.obstacles.route`: configurations joined by clear legs that
keep Ẽ). The coordinator decides its first leg in the round's decision
(``deferred``: the target still waits) and each further leg when the one
before has ended (:func:`next_leg`); the last carries the target
(``committed``). Every leg is a plain ULMC course from rest, which every
agent checks as any decision, so Theorem 4 holds leg by leg. A plan that
would need a route while the swarm moves waits for it to stop.

All of this is planned by :class:`MoveJob`, a pure job over frozen inputs
that the coordinator hands its adapter (:class:`~.actions.Compute`) rather
than running it inside the call that decides, so that the departure it
decides is checked against a fresh clock (:meth:`.coordinator.Coordinator.
coord_computed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

from agent.config import SwarmConfig
from agent.messages import MAX_STAGES, Decision, RoundStart
from agent.protocol.checks import blend_problem, grown, legs_problem
from agent.protocol.decisions import build, stages
from agent.protocol.records import Committed
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from planner import PlannerError, Point, Topology
from planner.blend import Blend, Course, transition
from planner.obstacles import route
from planner.ulmc import Braked

__all__ = [
    "BLEND_CLEARANCE_M",
    "ROUTE_CLEARANCE_M",
    "Move",
    "MoveJob",
    "Pending",
    "Planning",
    "RouteLegs",
    "first_leg",
    "next_leg",
    "route_legs",
    "switch",
]

ROUTE_CLEARANCE_M = 2.0
"""A route is planned around circles grown by this much where one exists (room for the
airframes' tracking), else around the circles themselves."""

BLEND_CLEARANCE_M = 0.05
"""The coordinator keeps its blends this much farther from each circle than every agent's
check asks (which rebuilds the blend from the wire), so that rounding never splits them."""


class Planning(Protocol):
    """What planning a motion reads: the configuration, Ẽ and the committed plan."""

    @property
    def cfg(self) -> SwarmConfig: ...

    @property
    def topo(self) -> Topology: ...

    @property
    def committed(self) -> Committed: ...


def _t_move(c: Course) -> float:
    """The move time at ``v_max`` of a course's longest leg (what a decision carries)."""
    p = c.profile
    base = p.base if isinstance(p, Braked) else p
    return base.length / base.v


def switch(
    view: Planning, dests: dict[int, Point], t_go: float, now: float
) -> tuple[dict[int, Point], float, float, float, Blend | None, str]:
    """How the running plan becomes the one to ``dests`` from ``t_go``, decided at ``now``.

    Returns ``(starts, t_dep, t_move, t_brake, blend, why)``: a blend
    (``blend`` set, departing at ``t_go``), or braking from ``t_brake``
    then departing from rest at ``t_dep`` (``why`` says why). A blend in
    its window cannot brake along a line: when no blend fits (or blends would
    nest deeper than the wire carries), the switch waits for the window's
    end, where the motion is a straight course. A blend that would cut into
    an obstacle brakes there too. A blend starts from the running motion as
    it is at ``now`` (its windows still open then are kept), so that every
    UAV flies the same motion from the decision on: settled at ``t_go``, a
    window closing before it would be replaced by its course ahead of time
    (a 7.9 m jump in the setpoints), and a hold meanwhile would halt it on two
    different motions either side of ``t_go``.

    Raises
    ------
    PlannerError
        When the running motion and ``dests`` name different UAVs.
    """
    c = view.committed
    v, a = view.cfg.v_max, view.cfg.a_max
    t0 = t_go
    tr = transition(c.motion, dests, t0, v_max=v, a_max=a, flown_from=now)
    if tr is None or (isinstance(tr.motion, Blend) and len(stages(tr.motion.old)) > MAX_STAGES):
        t0 = max(t_go, c.blend_end)
        tr = transition(c.motion, dests, t0, v_max=v, a_max=a, flown_from=now)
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


def route_legs(
    view: Planning, starts: dict[int, Point], dests: dict[int, Point]
) -> tuple[dict[int, Point], ...]:
    """The legs of a clear route from ``starts`` (at rest) to ``dests``, first to last.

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
    return tuple(configs[1:])


def first_leg(
    view: SwarmView,
    start: RoundStart,
    starts: dict[int, Point],
    legs: tuple[dict[int, Point], ...],
    t_dep: float,
    why: str,
) -> tuple[Decision, RouteLegs]:
    """Round ``start``'s decision flying the first of a route's ``legs`` from rest, and the rest."""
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
    changes: TopologyChanges, rt: RouteLegs, now: float
) -> tuple[Decision, RouteLegs | None] | None:
    """The decision flying route ``rt``'s next leg from where the last one ended, and the rest.

    None when the route has nothing left to do (its target is no longer
    waiting). The last leg's decision is ``committed`` with the target.
    """
    view = changes.view
    c = view.committed
    w = next((w for w in c.waiting if w[0] == rt.target_id), None)
    if w is None or rt.target_id in view.final or not rt.legs:
        return None
    nxt, rest = rt.legs[0], rt.legs[1:]
    starts = {u: c.position(u, now) for u in view.topo.ids}
    _, t_dep, t_move = changes.move_times(now, starts, nxt)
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


@dataclass(frozen=True, slots=True)
class Move:
    """How the swarm gets into a round's plan: what :class:`MoveJob` planned.

    ``starts``, ``t_dep``, ``t_move``, ``t_brake`` and ``blend`` are the
    decision's motion (:func:`switch`) to TP3's ``dests``; ``why`` says why it brakes to rest
    first ("" when it blends or starts from rest). ``blocked`` says why the
    straight legs are not clear; from rest, ``legs`` is then the route around
    the obstacles, or ``failed`` why there is none. ``failed`` also says why
    no transition was found. ``t_go`` is the departure bid it was planned for.
    """

    t_go: float
    running: bool
    dests: dict[int, Point]
    starts: dict[int, Point]
    t_dep: float
    t_move: float
    t_brake: float = 0.0
    blend: Blend | None = None
    why: str = ""
    blocked: str | None = None
    legs: tuple[dict[int, Point], ...] = ()
    failed: str = ""


@dataclass(frozen=True, slots=True)
class Pending:
    """A motion the coordinator asked its adapter to plan: the job's token and what it used.

    ``asked`` is the clock of the call that asked (the elapsed time to the
    result is measured from it), ``tries`` how many jobs this round has asked
    so far, ``after`` the committed plan's round it planned from.
    """

    token: int
    dests: dict[int, Point]
    asked: float
    tries: int
    after: int


@dataclass(frozen=True, slots=True)
class MoveJob:
    """The motion into the plan to ``dests`` from ``t_go``: a pure job over frozen inputs.

    ``committed`` is a copy of the running plan taken when the job was made
    (the protocol replaces its plan, never changes the one a job holds).
    ``blend`` False brakes instead of blending (the configuration's
    ``[swarm] blend``, or the coordinator's fallback when planning runs too
    long); ``route`` False plans no route around the obstacles (the
    fallback's: a route is unbounded work).
    """

    cfg: SwarmConfig
    topo: Topology
    committed: Committed
    dests: dict[int, Point]
    t_go: float
    t_move: float
    now: float
    """When the motion is decided (a blend keeps the running windows still open then)."""
    blend: bool
    route: bool = True

    def __call__(self) -> Move:
        """Plan the motion (Alg. 3's common profile, a blend or braking first; a route)."""
        c, dests, t_go, t_move = self.committed, self.dests, self.t_go, self.t_move
        ids = self.topo.ids
        running = c.running(t_go)
        t_brake = 0.0
        blend: Blend | None = None
        why = ""
        if c.before is not None and self.now < c.t_dep:
            # Still braking (or flying out) into a plan that has not departed: this one
            # replaces it, from the same stop (the braking goes on: t_brake at that plan's
            # departure). Never a blend from it: until it departs the swarm flies the plan
            # before it, which a blend's motion does not contain.
            t_brake = c.t_dep
            t_dep = max(t_go, c.t_dep)
            starts = dict(c.starts)
        elif running and not self.blend:
            # Stop the running plan (together, on its common profile), then start this one;
            # a blend cannot brake along a line: its window ends first.
            t_brake = max(t_go, c.t_dep, c.blend_end)
            stop = c.braked(t_brake)
            t_dep = stop.profile.t_end
            starts = {u: stop.position(u, t_dep) for u in ids}
            why = "blending is off (swarm.blend)" if not self.cfg.blend else "planning ran late"
        elif running:
            # Blend the running motion into this plan (planner.blend.transition, as `tpmp plan`
            # does); brake to rest first only where no blend keeps the limits.
            try:
                starts, t_dep, t_move, t_brake, blend, why = switch(self, dests, t_go, self.now)
            except PlannerError as e:  # (TP3 named every member: not expected)
                return Move(t_go, running, dests, {}, t_go, t_move, failed=str(e))
        else:
            t_dep = t_go
            starts = {u: c.position(u, t_dep) for u in ids}
        move = Move(t_go, running, dests, starts, t_dep, t_move, t_brake, blend, why)
        blocked = legs_problem(self.cfg, starts, dests)
        if blocked is None:
            return move
        if running or not self.route:
            return replace(move, blocked=blocked)
        try:
            return replace(move, blocked=blocked, legs=route_legs(self, starts, dests))
        except PlannerError as e:
            return replace(move, blocked=blocked, failed=str(e))

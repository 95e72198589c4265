"""Decisions: the one builder every outcome goes through, and the motions they carry.

:func:`build` fills what a decision always repeats — the running plan, the
topology in force — so a decision carries the swarm's whole state;
:func:`stages` and :func:`blend_of` turn a plan's motion into the wire's
stages and back. The check each agent makes before flying one is
:mod:`.checks`.
"""

from __future__ import annotations

from typing import Literal

from agent.messages import XY, Decision, Stage
from agent.protocol.records import pack, xy
from agent.protocol.view import SwarmView
from planner import Point, Topology
from planner.blend import (
    Blend,
    Course,
    Motion,
)
from planner.ulmc import Profile

__all__ = ["Outcome", "blend_of", "build", "stages"]

Outcome = Literal["committed", "deferred", "given_up", "aborted", "topology"]


def stages(motion: Motion) -> list[Stage]:
    """``motion``'s courses as wire stages, oldest first (each blend's window on its course).

    A blend's new course departs when its window opens (:func:`planner.blend.blend_into`).
    """
    if isinstance(motion, Course):
        return [_stage(motion, 0.0)]
    return [*stages(motion.old), _stage(motion.new, motion.duration_s)]


def _stage(c: Course, blend_s: float) -> Stage:
    p = c.profile
    assert isinstance(p, Profile), "a blend joins running courses, never braked ones"
    return Stage(
        t_dep=p.t_dep,
        t_move=p.length / p.v,
        v0=p.v0,
        blend_s=blend_s,
        starts=pack(dict(c.start)),
        dests=pack(dict(c.dest)),
    )


def _course(st: Stage, v_max: float, a_max: float) -> Course:
    profile = Profile(st.t_dep, st.t_move * v_max, v_max, a_max, st.v0)
    return Course(xy(st.starts), xy(st.dests), profile)


def blend_of(m: Decision, *, v_max: float, a_max: float) -> Blend | None:
    """The blended motion decision ``m`` flies, rebuilt from its stages; None without a blend.

    Raises
    ------
    PlannerError
        When the stages do not make a motion (unequal UAVs, an impossible profile).
    """
    if m.blend_s <= 0:
        return None
    top = Stage(
        t_dep=m.t_dep, t_move=m.t_move, v0=m.v0, blend_s=m.blend_s, starts=m.starts, dests=m.dests
    )
    motion: Motion | None = None
    for st in [*m.blend_from, top]:
        course = _course(st, v_max, a_max)
        motion = course if motion is None else Blend(motion, course, st.t_dep, st.blend_s)
    assert isinstance(motion, Blend)  # the top stage blends into at least one stage
    return motion


def build(
    view: SwarmView,
    r: int,
    outcome: Outcome,
    target_id: int,
    *,
    move: tuple[dict[int, Point], dict[int, Point], float, float] | None = None,
    t_brake: float = 0.0,
    plan_targets: dict[int, Point] | None = None,
    waiting: list[XY] | None = None,
    reason: str = "",
    change: tuple[Topology, float, str] | None = None,
    blend: Blend | None = None,
) -> Decision:
    """A decision; what it does not set repeats the committed plan and the topology in force.

    ``move`` is ``(starts, dests, t_dep, t_move)``; ``change`` is a new
    topology with its switch time and why (``outcome`` ``topology``);
    ``blend`` is the blended motion into ``move``'s course (the course's
    profile gives the flying start ``v0``). Without ``move``, the committed
    plan is repeated with its blend.
    """
    c = view.committed
    starts, dests, t_dep, t_move = (
        move
        if move is not None
        else (
            c.starts,
            c.dests,
            c.t_dep,
            c.t_move,
        )
    )
    if move is None:
        blend = c.blend
    v0, blend_s, blend_from = 0.0, 0.0, []
    if blend is not None:
        v0, blend_s, blend_from = _stage(blend.new, 0.0).v0, blend.duration_s, stages(blend.old)
    elif move is None and isinstance(c.profile, Profile):
        v0 = c.profile.v0
    if change is not None:  # a topology change: the next version, switching at t_switch
        topo, t_switch, text = change
        version, members, edges = view.version + 1, list(topo.ids), list(topo.edges)
    elif view.version > 0:  # the topology in force, as changed before
        version, members, edges = view.version, list(view.topo.ids), list(view.topo.edges)
        t_switch, text = view.t_switch, ""
    else:  # the configured topology: nothing to say
        version, members, edges, t_switch, text = 0, [], [], 0.0, ""
    return Decision(
        r=r,
        outcome=outcome,
        target_id=target_id,
        t_dep=t_dep,
        t_move=t_move,
        t_brake=t_brake,
        starts=pack(starts),
        dests=pack(dests),
        plan_targets=pack(c.plan_targets if plan_targets is None else plan_targets),
        waiting=list(c.waiting if waiting is None else waiting),
        reason=reason,
        version=version,
        members=members,
        edges=edges,
        t_switch=t_switch,
        change=text,
        v0=v0,
        blend_s=blend_s,
        blend_from=blend_from,
    )

"""The check each agent makes before it flies a decision, and the obstacle checks.

:func:`problem` is what each agent asks before it flies one (issue 12): the
numbers are finite, every destination lies in the operating area, each leg
fits ``v_max`` in ``t_move``, every edge holds at the start (within r_c) and at
the destination (within r_c - margin, or no longer than it already was), and
the lists are consistent, and no UAV's motion enters an obstacle circle or
leaves the fence (issue 15 §2). It returns the reason to refuse, or None.
:func:`legs_problem` and :func:`blend_problem` are the obstacle checks, which
the coordinator also asks before it picks a motion.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

from shapely.geometry import Polygon

from agent.config import SwarmConfig
from agent.messages import MAX_STAGES, Decision
from agent.protocol.decisions import blend_of
from agent.protocol.records import xy
from agent.protocol.view import SwarmView
from planner import Point, Topology, TopologyError
from planner.blend import (
    A_HEADROOM,
    MAX_BLEND_S,
    V_HEADROOM,
    Blend,
    extremes,
)
from planner.errors import PlannerError
from planner.obstacles import in_fence, legs_clear, motion_clear, segment_clear
from planner.tp3 import Obstacle

__all__ = [
    "START_TOLERANCE_M",
    "blend_problem",
    "fence",
    "grown",
    "legs_problem",
    "problem",
]

_EPS = 1e-6

START_TOLERANCE_M = 10.0
"""A decision may start a UAV at most this far from where its leg (or its fix) puts it."""


BLEND_TOLERANCE_M = 1e-3
"""A blended plan must start where the motion it blends from is at its departure (m)."""


@functools.cache
def _fence_of(area: tuple[Point, ...]) -> tuple[Point, ...] | None:
    poly = Polygon(area)
    return None if poly.convex_hull.area <= poly.area * (1 + 1e-9) else area


def fence(cfg: SwarmConfig) -> tuple[Point, ...] | None:
    """The operating area as a fence for legs, or None where it is convex.

    A straight leg, a braking stretch along it, and a blend (a convex
    combination of two such) between points of a convex area stay inside
    it: only a non-convex area needs checking along the way.
    """
    return _fence_of(cfg.area)


def grown(cfg: SwarmConfig, grow_m: float) -> tuple[Obstacle, ...]:
    """The configured obstacle circles, each radius grown by ``grow_m`` (room to spare)."""
    if grow_m <= 0:
        return cfg.obstacles
    return tuple(Obstacle(o.x, o.y, o.r + grow_m) for o in cfg.obstacles)


def legs_problem(
    cfg: SwarmConfig,
    starts: Mapping[int, Point],
    dests: Mapping[int, Point],
    *,
    grow_m: float = 0.0,
) -> str | None:
    """Why some UAV's straight leg ``starts[u] -> dests[u]`` is not clear, or None.

    Clear: out of every ``[swarm] obstacles`` circle (grown by ``grow_m``)
    and, for a UAV that starts inside a non-convex area, inside it all along.
    """
    fen = fence(cfg)
    if not cfg.obstacles and fen is None:
        return None
    obstacles = grown(cfg, grow_m)
    ids = [u for u in sorted(dests) if u in starts]
    a, b = {u: starts[u] for u in ids}, {u: dests[u] for u in ids}
    if not legs_clear(a, b, obstacles):
        blocked = next(
            (
                (u, k)
                for u in ids
                for k, o in enumerate(obstacles)
                if not segment_clear(a[u], b[u], [o])
            ),
            (ids[0], 0),  # (one check of all circles at once and one per circle agree)
        )
        u, k = blocked
        o = cfg.obstacles[k]
        return (
            f"UAV {u}'s leg {_pt(a[u])} -> {_pt(b[u])} crosses obstacle {k} "
            f"({o.x:g}, {o.y:g}, r = {o.r:g} m)"
        )
    if fen is not None:
        for u in ids:
            if in_fence(a[u], fen) and not legs_clear({u: a[u]}, {u: b[u]}, (), fen):
                return f"UAV {u}'s leg {_pt(a[u])} -> {_pt(b[u])} leaves the operating area"
    return None


def blend_problem(
    cfg: SwarmConfig, blend: Blend, *, dt_s: float = 0.1, grow_m: float = 0.0
) -> str | None:
    """Why blend ``blend`` cuts into an obstacle (or out of the fence) in its window, or None.

    After the window the motion is its new course's straight legs, which
    :func:`legs_problem` checks.
    """
    fen = fence(cfg)
    if not cfg.obstacles and fen is None:
        return None
    t0 = blend.t0
    if motion_clear(
        blend,
        grown(cfg, grow_m),
        fen,
        t0,
        t0 + blend.duration_s,
        a_max=A_HEADROOM * cfg.a_max,
        dt=dt_s,
    ):
        return None
    return f"its blend ({blend.duration_s:.1f} s) cuts into an obstacle or out of the area"


def _pt(p: Point) -> str:
    return f"({p[0]:.1f}, {p[1]:.1f})"


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def problem(view: SwarmView, m: Decision, now: float) -> str | None:
    """Why this agent must not fly decision ``m``, or None if it passes every check."""
    cfg = view.cfg
    if not _finite(m.t_dep, m.t_move, m.t_brake, m.t_switch) or m.t_move < 0:
        return "a time is not a finite, non-negative number"
    members = set(m.members) if m.version > 0 else set(view.cfg.topology.ids)
    starts, dests = xy(m.starts), xy(m.dests)
    c = view.committed
    same = (m.t_dep, m.t_move, starts, dests) == (c.t_dep, c.t_move, c.starts, c.dests)
    # (a decision that repeats the committed motion departs when it did: the swarm's
    # initial plan "departed" at 0 s, and a swarm may hover on one plan for hours)
    far = abs(m.t_dep - now) > 3600.0 and not same
    if far or (abs(m.t_brake - now) > 3600.0 and m.t_brake > 0):
        return "its departure is more than an hour away"
    if len(starts) != len(m.starts) or len(dests) != len(m.dests):
        return "a UAV is listed twice"
    if set(dests) != members or set(starts) != members:
        return "it does not list every UAV"
    unknown = sorted(members - view.known)
    if unknown:
        return f"it names unknown UAV(s) {unknown}"
    for u in members:
        if not (view.plausible(*starts[u]) and cfg.in_area(dests[u])):
            return f"UAV {u}'s destination lies outside the operating area"
        if math.dist(starts[u], dests[u]) > m.t_move * cfg.v_max + 1e-3:
            return f"UAV {u}'s leg is faster than v_max = {cfg.v_max:g} m/s"
    mine = starts.get(view.me)
    if mine is not None and not same and view.member and view.me in c.dests:
        # our start must be where we will be: no decision makes a UAV jump
        leg = view.leg.planned_brake(m.t_brake) if m.t_brake > 0 else view.leg
        expect = leg.setpoint(max(m.t_dep, now))[0]
        tol = max(START_TOLERANCE_M, 3 * cfg.timing.arrival_tolerance_m)
        off = min(math.dist(mine, expect), math.dist(mine, view.position))
        if off > tol:
            return f"its start for UAV {view.me} is {off:.1f} m from where it will be"
    for tid, x, y in [*m.plan_targets, *m.waiting]:
        if not cfg.in_area((x, y)):
            return f"target {tid} lies outside the operating area"
        t = view.targets.get(tid)
        if t is not None and math.dist((t.x, t.y), (x, y)) > 1e-3:
            return f"target {tid} is not where it was accepted"
    if m.outcome == "deferred" and all(w[0] != m.target_id for w in m.waiting):
        return f"deferred target {m.target_id} is not among the waiting ones"
    if m.version > 0:
        try:
            new = Topology(m.members, m.edges)
        except TopologyError as e:
            return f"its topology is not a tree: {e}"
    else:
        new = view.cfg.topology
    old = view.topology_at(now) if m.version > view.version else new
    gone = set(view.gone)

    def kept(e: tuple[int, int]) -> bool:
        return not set(e) & gone and set(e) <= members

    flown = [e for e in old.edges if kept(e)]  # in force during the move
    was = view.committed.dests
    longest = max((math.dist(starts[a], starts[b]) for a, b in flown), default=0.0)
    for a, b in flown:
        at_start = math.dist(starts[a], starts[b])
        if at_start > cfg.r_c + _EPS:
            return f"edge ({a}, {b}) is {at_start:.1f} m at the start, over r_c = {cfg.r_c:g} m"
    for a, b in sorted({e for e in (*flown, *new.edges) if kept(e)}):
        at_dest = math.dist(dests[a], dests[b])
        before = math.dist(was[a], was[b]) if a in was and b in was else 0.0
        at_start = math.dist(starts[a], starts[b])
        # a change may leave an edge as long as the longest it starts from (Alg. 5's range);
        # a plan may keep an edge as long as it already is
        grown = longest if m.version > view.version else max(at_start, before)
        if at_dest > max(view.r_plan, min(grown, cfg.r_c)) + _EPS:
            return (
                f"edge ({a}, {b}) would be {at_dest:.1f} m, over r_c - margin = {view.r_plan:g} m"
            )
    return _blend_problem(view, m, members, flown) or _clear_problem(view.cfg, m)


def _clear_problem(cfg: SwarmConfig, m: Decision) -> str | None:
    """Why decision ``m``'s motion is not clear of the obstacles and the fence, or None.

    Its straight legs and its blend's window; a braking stretch runs along
    the running plan's legs, which were checked when it was decided.
    """
    why = legs_problem(cfg, xy(m.starts), xy(m.dests))
    if why is not None or m.blend_s <= 0:
        return why
    motion = blend_of(m, v_max=cfg.v_max, a_max=cfg.a_max)  # (_blend_problem built it already)
    assert motion is not None
    return blend_problem(cfg, motion)


def _blend_problem(
    view: SwarmView, m: Decision, members: set[int], flown: list[tuple[int, int]]
) -> str | None:
    """Why decision ``m``'s blend must not be flown, or None.

    Every stage lists every UAV and fits ``v_max``; every Ẽ edge is within
    ``r_c`` at both ends of every course (a blend's edges are convex
    combinations of them); the plan starts where the motion it blends from is
    at ``t_dep``; the window keeps the blend limits; a braked plan does not
    cut a running blend's window short.
    """
    cfg = view.cfg
    if m.t_brake > 0 and m.t_brake < view.committed.blend_end - _EPS:
        return "it brakes the running blend inside its window"
    if not (0.0 <= m.v0 <= cfg.v_max):
        return f"its start speed {m.v0:g} m/s is outside 0..v_max"
    if m.blend_s <= 0:
        if m.v0 > 0:
            return "it starts flying without a blend (a jump in velocity)"
        return "it carries a blend without a window" if m.blend_from else None
    if not m.blend_from or len(m.blend_from) > MAX_STAGES:
        return f"its blend needs 1 to {MAX_STAGES} earlier courses"
    if m.blend_s > MAX_BLEND_S:
        return f"its blend window {m.blend_s:g} s is longer than {MAX_BLEND_S:g} s"
    if m.blend_from[0].blend_s != 0 or any(st.blend_s <= 0 for st in m.blend_from[1:]):
        return "its blend's windows do not chain"
    t_prev = -math.inf
    for st in m.blend_from:
        starts, dests = xy(st.starts), xy(st.dests)
        if set(starts) != members or set(dests) != members or len(starts) != len(st.starts):
            return "a course of its blend does not list every UAV once"
        if not (_finite(st.t_dep, st.t_move, st.v0) and st.t_move >= 0 and st.t_dep >= t_prev):
            return "a course of its blend has a bad time"
        t_prev = st.t_dep
        for u in members:
            if not (view.plausible(*starts[u]) and view.plausible(*dests[u])):
                return f"a course of its blend puts UAV {u} outside the operating area"
            if math.dist(starts[u], dests[u]) > st.t_move * cfg.v_max + 1e-3:
                return f"a course of its blend is faster than v_max = {cfg.v_max:g} m/s"
        for a, b in flown:
            longest = max(math.dist(starts[a], starts[b]), math.dist(dests[a], dests[b]))
            if longest > cfg.r_c + _EPS:
                return f"a course of its blend stretches edge ({a}, {b}) to {longest:.1f} m"
    if m.t_dep < t_prev:
        return "its blend starts before the motion it blends from"
    try:
        motion = blend_of(m, v_max=cfg.v_max, a_max=cfg.a_max)
    except PlannerError as e:
        return f"its blend is not a motion: {e}"
    assert motion is not None
    at = motion.old.positions(m.t_dep)
    if any(math.dist(at[u], p) > BLEND_TOLERANCE_M for u, p in xy(m.starts).items()):
        return "its plan does not start where the motion it blends from is"
    v_peak, a_peak = extremes(motion, m.t_dep, m.t_dep + m.blend_s)
    # the planner kept the limits on its own samples; between samples a maximum may peek out
    if v_peak > V_HEADROOM * cfg.v_max * 1.01 or a_peak > A_HEADROOM * cfg.a_max * 1.01:
        return f"its blend flies {v_peak:.1f} m/s, {a_peak:.2f} m/s², over the limits"
    return None

"""The swarm as the ground station sees it: latest states, routes, targets, alarms.

:class:`SwarmView` folds messages, in the order heard, into the current
picture; the live status, the demo's progress and its summary all read it.
:func:`snapshot` turns that picture into plain JSON values: the line that
``tpmp gcs status --json`` prints and the frame the web page draws
(``docs/operator.md`` lists the fields).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from agent.messages import (
    MAX_TARGETS,
    Alarm,
    Decision,
    Event,
    InView,
    Leaving,
    Message,
    Routes,
    State,
    TargetStatus,
)

__all__ = ["SwarmView", "TopologyTimeline", "edge_band", "heading_deg", "snapshot"]

MOVING_M_S = 0.3
"""Below this ground speed a UAV has no heading (its velocity is noise)."""
MAX_REFUSED = 50
"""A snapshot lists only the latest refusals (their count is complete)."""

Edge = tuple[int, int]


@dataclass(slots=True)
class TopologyTimeline:
    """Which Ẽ edges are in force when, from what the swarm published.

    A topology decision's edges take over at its ``t_switch``. A UAV that
    announced its departure (``leaving``), or whose neighbours reported it lost
    (``neighbour_lost``), has no edge in force from then until the next switch,
    which leaves it out.
    """

    initial: tuple[Edge, ...]
    changes: dict[int, tuple[float, tuple[Edge, ...]]] = field(default_factory=dict)
    gone: dict[int, float] = field(default_factory=dict)

    def add(self, msg: Message) -> None:
        """Fold one message."""
        if isinstance(msg, Decision) and msg.version > 0 and msg.version not in self.changes:
            self.changes[msg.version] = (msg.t_switch, tuple((a, b) for a, b in msg.edges))
        elif isinstance(msg, Leaving):
            self.out(msg.uav, msg.t)
        elif isinstance(msg, Alarm) and msg.kind == "neighbour_lost" and msg.peer is not None:
            self.out(msg.peer, msg.t)

    def out(self, uav: int, since: float) -> None:
        """``uav`` has no edge in force from ``since`` (until a switch leaves it out)."""
        self.gone[uav] = min(self.gone.get(uav, math.inf), since)

    def edges_at(self, t: float) -> list[Edge]:
        """The edges in force at time ``t``.

        Examples
        --------
        >>> tl = TopologyTimeline(((0, 1), (1, 2)))
        >>> tl.out(2, 10.0)
        >>> tl.edges_at(5.0), tl.edges_at(11.0)
        ([(0, 1), (1, 2)], [(0, 1)])
        """
        switches = sorted(self.changes.values())
        edges = list(self.initial)
        for ts, e in switches:
            if ts <= t:
                edges = list(e)
        away = {
            u
            for u, since in self.gone.items()
            if since <= t and not any(since <= ts <= t for ts, _ in switches)
        }
        return [e for e in edges if not set(e) & away]


@dataclass(slots=True)
class SwarmView:
    """What is known now, from what was heard."""

    uavs: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    r_c: float
    states: dict[int, State] = field(default_factory=dict)
    heard: dict[int, float] = field(default_factory=dict)
    routes: dict[int, Routes] = field(default_factory=dict)
    targets: dict[int, TargetStatus] = field(default_factory=dict)
    in_view: dict[int, InView] = field(default_factory=dict)
    """Per target, the earliest report of a UAV that had it within ``r_s`` (issue 15)."""
    refused: list[TargetStatus] = field(default_factory=list)
    alarms: list[Alarm] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    epoch: int = 0
    longest_edge: float = 0.0
    members: tuple[int, ...] = ()
    """The UAVs in Ẽ now (the configured ones until a topology change is heard)."""
    version: int = 0
    changes: list[Decision] = field(default_factory=list)
    """Every topology decision heard, in version order."""
    _next: tuple[float, Decision] | None = None

    def __post_init__(self) -> None:
        if not self.members:
            self.members = tuple(sorted({u for e in self.edges for u in e} or self.uavs))

    def add(self, t: float, msg: Message) -> None:
        """Fold one message heard at time ``t``."""
        if self._next is not None and getattr(msg, "t", t) >= self._next[0]:
            d = self._next[1]
            self.members, self.edges, self.version = tuple(d.members), tuple(d.edges), d.version
            self._next = None
        if isinstance(msg, State):
            if msg.uav in self.uavs:
                self.states[msg.uav] = msg
                self.heard[msg.uav] = t
                self.epoch = max(self.epoch, msg.epoch)
                for length in self.edge_lengths().values():
                    self.longest_edge = max(self.longest_edge, length)
        elif isinstance(msg, Routes):
            self.routes[msg.uav] = msg
        elif isinstance(msg, TargetStatus):
            if msg.status == "refused" or msg.target_id is None:
                self.refused.append(msg)
            else:
                old = self.targets.get(msg.target_id)
                if old is None or old.status != "covered":
                    self.targets[msg.target_id] = msg
        elif isinstance(msg, InView):
            old_view = self.in_view.get(msg.target_id)
            room = old_view is not None or len(self.in_view) < MAX_TARGETS
            if msg.uav in self.uavs and room and (old_view is None or msg.t < old_view.t):
                self.in_view[msg.target_id] = msg
        elif isinstance(msg, Alarm):
            self.alarms.append(msg)
        elif isinstance(msg, Event):
            self.events.append(msg)
        elif isinstance(msg, Decision):
            self.epoch = max(self.epoch, msg.r)
            pending = self._next[1].version if self._next is not None else self.version
            if msg.version > pending:
                self._next = (msg.t_switch, msg)
            if msg.outcome == "topology" and all(d.version != msg.version for d in self.changes):
                self.changes.append(msg)

    def edge_lengths(self) -> dict[tuple[int, int], float]:
        """Length of every Ẽ edge whose ends have both reported, from their reports."""
        out = {}
        for a, b in self.edges:
            sa, sb = self.states.get(a), self.states.get(b)
            if sa is not None and sb is not None:
                out[(a, b)] = math.dist((sa.x, sa.y), (sb.x, sb.y))
        return out

    def status(self, target_id: int) -> str:
        """A target's latest status; ``in_view`` for an open one some UAV has reported in view.

        ``covered`` stays the coordinator's phase-end word: a target may be in
        view long before it is covered.
        """
        st = self.targets[target_id].status
        if st in ("accepted", "waiting") and target_id in self.in_view:
            return "in_view"
        return st

    def count(self, status: str) -> int:
        """Targets whose latest status (:meth:`status`) is ``status``."""
        return sum(1 for tid in self.targets if self.status(tid) == status)


def heading_deg(vx: float, vy: float) -> float | None:
    """Compass heading (degrees clockwise from north) of the velocity, ``None`` when at rest.

    Examples
    --------
    >>> heading_deg(0.0, 5.0), heading_deg(5.0, 0.0), heading_deg(0.0, -5.0), heading_deg(0, 0)
    (0.0, 90.0, 180.0, None)
    """
    if math.hypot(vx, vy) < MOVING_M_S:
        return None
    return round(math.degrees(math.atan2(vx, vy)) % 360.0, 1)


def edge_band(length_m: float | None, r_c: float, margin_m: float) -> str:
    """``ok``, ``amber`` (past ``r_c - margin_m``), ``red`` (past ``r_c``) or ``unknown``.

    Examples
    --------
    >>> [edge_band(d, 70.0, 5.0) for d in (10.0, 65.0, 66.0, 70.0, 70.1, None)]
    ['ok', 'ok', 'amber', 'amber', 'red', 'unknown']
    """
    if length_m is None:
        return "unknown"
    if length_m > r_c:
        return "red"
    return "amber" if length_m > r_c - margin_m else "ok"


def _num(v: float, digits: int = 2) -> float:
    return round(float(v), digits)


def snapshot(
    view: SwarmView,
    now: float,
    *,
    name: str = "",
    margin_m: float = 5.0,
    timeline: TopologyTimeline | None = None,
) -> dict[str, Any]:
    """The swarm now as JSON values: UAVs, the edges in force with their lengths, targets.

    ``timeline`` (if given) decides the edges in force at ``now``; otherwise
    the view's current Ẽ is used.
    """
    edges = timeline.edges_at(now) if timeline is not None else list(view.edges)
    uavs: list[dict[str, Any]] = []
    for u in view.uavs:
        s = view.states.get(u)
        if s is None:
            uavs.append({"id": u, "heard_s_ago": None})
            continue
        uavs.append(
            {
                "id": u,
                "heard_s_ago": _num(now - view.heard[u], 1),
                "phase": s.phase,
                "mode": s.mode,
                "armed": s.armed,
                "battery": _num(s.battery, 3) if s.battery >= 0 else None,
                "x": _num(s.x),
                "y": _num(s.y),
                "alt": _num(s.alt),
                "vx": _num(s.vx),
                "vy": _num(s.vy),
                "heading_deg": heading_deg(s.vx, s.vy),
                "dest_x": _num(s.dest_x),
                "dest_y": _num(s.dest_y),
                "covered": list(s.covered),
                "coordinator": s.coordinator,
                "link_ok": s.link_ok,
                "version": s.version,
                "clock_offset_s": _num(s.clock_offset_s, 3)
                if s.clock_offset_s is not None
                else None,
            }
        )
    out_edges = []
    for a, b in edges:
        sa, sb = view.states.get(a), view.states.get(b)
        length = math.dist((sa.x, sa.y), (sb.x, sb.y)) if sa and sb else None
        out_edges.append(
            {
                "a": a,
                "b": b,
                "length_m": _num(length) if length is not None else None,
                "band": edge_band(length, view.r_c, margin_m),
            }
        )
    targets = []
    for st in sorted(view.targets.values(), key=lambda st: st.target_id or 0):
        seen = view.in_view.get(st.target_id) if st.target_id is not None else None
        targets.append(
            {
                "id": st.target_id,
                "status": view.status(st.target_id) if st.target_id is not None else st.status,
                "x": _num(st.x),
                "y": _num(st.y),
                "by": st.by,
                "reason": st.reason,
                "t": st.t,
                "in_view_t": seen.t if seen is not None else None,
                "in_view_by": seen.uav if seen is not None else None,
            }
        )
    refused = [
        {"id": st.target_id, "x": _num(st.x), "y": _num(st.y), "reason": st.reason, "t": st.t}
        for st in view.refused[-MAX_REFUSED:]
    ]
    counts = {k: view.count(k) for k in ("waiting", "accepted", "in_view", "covered", "given_up")}
    counts["refused"] = len(view.refused)
    return {
        "t": round(now, 3),
        "swarm": name,
        "epoch": view.epoch,
        "version": view.version,
        "r_c": view.r_c,
        "margin_m": margin_m,
        "members": list(view.members),
        "uavs": uavs,
        "edges": out_edges,
        "longest_edge_m": _num(view.longest_edge),
        "counts": counts,
        "alarms": len(view.alarms),
        "targets": targets,
        "refused": refused,
    }

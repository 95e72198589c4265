"""Topology management (paper §5): leaves, failures, arrivals and reconfigurations.

Every change is decided by the coordinator with the swarm at rest and flown
as one move that keeps the old edges among the remaining UAVs; the new
topology holds from the move's end (``t_switch``). A move crossing an obstacle
is not routed: the swarm holds where it is and says why. A leave counts only once
the leaving UAV's own agent says so (its state reports ``leaving``) or its
liveliness token vanishes: a ``leaving`` message alone, which any peer could
forge, strands nobody.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from agent.errors import RemoteProtocolError
from agent.messages import Decision, Reconfigure
from agent.protocol.actions import Action, Depart
from agent.protocol.backing import Backing
from agent.protocol.checks import legs_problem
from agent.protocol.decisions import build
from agent.protocol.records import xy
from agent.protocol.states import Input, Membership, Motion
from agent.protocol.targets import Targets
from agent.protocol.view import SwarmView
from planner import (
    PlannerError,
    Point,
    Topology,
    TopologyError,
    join,
    reconfigure,
    recover,
)
from planner.ulmc import Profile

__all__ = ["TopologyChanges"]


@dataclass(eq=False, repr=False)
class TopologyChanges:
    """The coordinator's changes to Ẽ (recovery, arrivals, reconfiguration) and applying them."""

    view: SwarmView
    backing: Backing
    queue: Targets

    def __post_init__(self) -> None:
        self.reconfig: tuple[Topology, dict[int, Point] | None, str] | None = None
        self.after_switch: dict[int, Point] | None = None
        self.change_text = ""
        self._change_refused_at = -math.inf
        self._requests_seen: set[int] = set()

    # -- the coordinator's changes ----------------------------------------------------

    def at_rest(self, now: float) -> dict[int, Point] | None:
        """Every remaining member's reported position, if all are heard and standing still."""
        tm = self.view.cfg.timing
        moving = now < self.view.t_switch and not self.view.interrupted
        if moving or math.hypot(*self.view.velocity) > tm.rest_speed_m_s:
            return None
        out: dict[int, Point] = {self.view.me: self.view.position}
        for u in self.view.topo.ids:
            if u == self.view.me or u in self.view.gone:
                continue
            st = self.view.states.get(u)
            if (
                st is None
                or now - st.t > 1.0
                or not st.link_ok
                or st.version != self.view.version
                or math.hypot(st.vx, st.vy) > tm.rest_speed_m_s
            ):
                return None
            out[u] = (st.x, st.y)
        return out

    def _range_for(self, topo: Topology, pos: dict[int, Point]) -> float:
        """The range to plan a change with: r_c - margin, or the longest edge flown if longer."""
        longest = max(
            (
                math.dist(pos[a], pos[b])
                for a, b in topo.edges
                if a in pos and b in pos and a not in self.view.gone and b not in self.view.gone
            ),
            default=0.0,
        )
        return min(self.view.cfg.r_c, max(self.view.r_plan, longest + 1e-6))

    def move_times(
        self, now: float, starts: dict[int, Point], dests: dict[int, Point]
    ) -> tuple[float, float, float]:
        """A coordinator-planned move: longest leg (m), departure, and move time at v_max."""
        longest = max((math.dist(starts[u], dests[u]) for u in dests), default=0.0)
        return longest, now + self.view.cfg.timing.departure_lead_s, longest / self.view.cfg.v_max

    def _change(
        self,
        now: float,
        new: Topology,
        starts: dict[int, Point],
        dests: dict[int, Point],
        change: str,
        reason: str = "",
    ) -> list[Action]:
        """Decide a topology change: fly starts -> dests under the old edges, then switch."""
        blocked = legs_problem(self.view.cfg, starts, dests)
        if blocked is not None:
            text = f"{change}: not flown, {blocked}; holding"
            return self.refuse_change(now, "change_blocked", text)
        longest, t_dep, t_move = self.move_times(now, starts, dests)
        t_switch = Profile(t_dep, longest, self.view.cfg.v_max, self.view.cfg.a_max).t_end
        d = build(
            self.view,
            self.view.new_round(),
            "topology",
            -1,
            move=(starts, dests, t_dep, t_move),
            plan_targets={} if longest > 0 else None,
            waiting=self.view.requeued() if longest > 0 else None,
            reason=reason,
            change=(new, t_switch, change),
        )
        return self.queue.close(d, now)

    def refuse_change(self, now: float, code: str, text: str) -> list[Action]:
        """A change that cannot be made now: say so (at most every few seconds) and hold on."""
        if now - self._change_refused_at < 5.0:
            return []
        self._change_refused_at = now
        return self.view.event(now, code, text, "error")

    def coord_complete(self, now: float, pos: dict[int, Point] | None = None) -> list[Action]:
        """Finish a change whose move a hold cut short, from where everyone stopped.

        The stops lie on the move's straight legs at a common fraction, so
        the rest of the way keeps the same old edges (Theorem 4); lost UAVs
        stay where they are.
        """
        pos = pos or self.at_rest(now)
        if pos is None:
            return []
        full = {**pos, **{u: p for u, p in self.view.gone.items() if u in self.view.topo}}
        dests = {
            v: (full[v] if v in self.view.gone else self.view.committed.dests[v])
            for v in self.view.topo.ids
        }
        return self._change(
            now,
            self.view.topo,
            full,
            dests,
            f"{self.change_text} (completed)",
            "its move was held",
        )

    def coord_recover(self, now: float) -> list[Action]:
        """Alg. 5 for the lowest-id gone UAV, from the positions where everyone braked."""
        pos = self.at_rest(now)
        if pos is None:
            return []
        u = min(self.view.gone)
        full = {**pos, **self.view.gone}
        r = self._range_for(self.view.topo, full)
        try:
            rec = recover(
                self.view.topo, full, u, r_c=r, v_max=self.view.cfg.v_max, last=self.view.gone[u]
            )
        except PlannerError as e:
            return self.refuse_change(now, "recovery_failed", f"recovery of UAV {u}: {e}")
        starts = {v: full[v] for v in rec.topology.ids}
        # another lost UAV cannot fly: it stays where it was (its edges are not watched)
        dests = {v: (full[v] if v in self.view.gone else p) for v, p in rec.positions.items()}
        links = ", ".join(f"({a}, {b})" for a, b in rec.links) or "none"
        return self._change(
            now,
            rec.topology,
            starts,
            dests,
            f"UAV {u} left",
            f"hub {rec.hub}, links {links}, {rec.steps} steps of Alg. 5",
        )

    def coord_join(self, now: float) -> list[Action]:
        """Admit the lowest-id UAV asking to join, as a leaf of the nearest member (§5)."""
        pos = self.at_rest(now)
        if pos is None:
            return []
        u = min(self.view.join_requests)
        p = self.view.join_requests.pop(u)
        if u in self.view.topo:
            return self.view.event(now, "join_refused", f"UAV {u} is already a member", "warning")
        dests = dict(self.view.committed.dests)
        try:
            arrival = join(self.view.topo, dests, u, p, r_c=self.view.r_plan)
        except PlannerError as e:
            return self.view.event(now, "join_refused", f"UAV {u}: {e}", "warning")
        if arrival.parent is None or math.dist(pos[arrival.parent], p) > self.view.r_plan:
            return self.view.event(now, "join_refused", f"UAV {u}: its parent is out of range")
        dests[u] = p
        return self._change(
            now, arrival.topology, dests, dests, f"UAV {u} joined", f"leaf of {arrival.parent}"
        )

    def on_reconfigure(self, m: Reconfigure, now: float) -> list[Action]:
        """A request for a new topology Ẽ': checked now, carried out at rest."""
        if not self.view.is_coordinator or (m.request and m.request in self._requests_seen):
            return []
        if m.request:
            self._requests_seen.add(m.request)
        try:
            new = Topology(self.view.topo.ids, m.edges)
        except TopologyError as e:
            why = f"not a tree over the UAVs: {e}"
            return self.view.event(now, "reconfigure_refused", why, "warning")
        targets = xy(m.positions) if m.positions else None
        if targets is not None:
            if set(targets) != set(self.view.topo.ids):
                return self.view.event(
                    now, "reconfigure_refused", "positions must list every UAV", "warning"
                )
            outside = [u for u, p in targets.items() if not self.view.cfg.in_area(p)]
            bad = new.violations(targets, self.view.r_plan)
            if outside or bad:
                why = (
                    f"positions of {outside} lie outside the operating area"
                    if outside
                    else f"edge ({bad[0][0]}, {bad[0][1]}) is {bad[0][2]:.1f} m at the positions, "
                    f"over r_c - margin = {self.view.r_plan:g} m"
                )
                return self.view.event(now, "reconfigure_refused", why, "warning")
        self.reconfig = (new, targets, m.method)
        text = f"to edges {list(new.edges)} by {m.method}" + (
            ", then to the given positions" if targets else ""
        )
        return self.view.event(now, "reconfigure_accepted", text)

    def coord_reconfigure(self, now: float) -> list[Action]:
        """§5.2: move where Ẽ and Ẽ' both hold (shrink or solver), switch; the targets after."""
        pos = self.at_rest(now)
        if pos is None or self.reconfig is None:
            return []
        new, targets, method = self.reconfig
        self.reconfig = None
        how: Literal["shrink", "solver"] = "solver" if method == "solver" else "shrink"
        try:
            rc = reconfigure(
                self.view.topo,
                new,
                pos,
                r_c=self._range_for(self.view.topo, pos),
                v_max=self.view.cfg.v_max,
                method=how,
            )
        except PlannerError as e:
            return self.view.event(now, "reconfigure_refused", f"{method}: {e}", "error")
        blocked = legs_problem(self.view.cfg, pos, rc.at_switch)  # (coord_move checks the rest)
        if blocked is not None:
            why = f"{method}: its move is not routed around the obstacles: {blocked}"
            return self.view.event(now, "reconfigure_refused", why, "error")
        self.after_switch = targets
        return self._change(
            now,
            new,
            pos,
            rc.at_switch,
            f"reconfiguration ({rc.method})",
            f"L1 distance {rc.objective:.1f} m to the switch",
        )

    def coord_move(self, now: float) -> list[Action]:
        """After a reconfiguration's switch, fly to the requested positions under Ẽ'."""
        pos = self.at_rest(now)
        if pos is None or self.after_switch is None:
            return []
        dests, self.after_switch = self.after_switch, None
        blocked = legs_problem(self.view.cfg, pos, dests)
        if blocked is not None:
            why = f"the move to the given positions is not routed around the obstacles: {blocked}"
            return self.view.event(now, "reconfigure_refused", why, "error")
        _, t_dep, t_move = self.move_times(now, pos, dests)
        d = build(
            self.view,
            self.view.new_round(),
            "committed",
            -1,
            move=(pos, dests, t_dep, t_move),
            plan_targets={},
            waiting=self.view.requeued(),
            reason="reconfiguration: to the given positions",
        )
        return self.queue.close(d, now)

    # -- applying a change --------------------------------------------------------------

    def apply_topology(self, m: Decision, now: float) -> list[Action]:
        """A topology change: new members and edges, in force from ``m.t_switch``."""
        try:
            new = Topology(m.members, m.edges)
        except TopologyError as e:
            raise RemoteProtocolError(f"decision {m.r}: {e}") from None
        _ = new.hop_matrix  # now, not in the next round
        if (new.ids, new.edges) != (self.view.topo.ids, self.view.topo.edges):
            self.view.prev_topo = self.view.topo  # a completed change keeps the one it started from
        self.view.topo = new
        self.view.interrupted = False
        self.change_text = m.change.removesuffix(" (completed)")
        self.view.version, self.view.t_switch = m.version, m.t_switch
        self.view.gone = {u: p for u, p in self.view.gone.items() if u in new}
        self.view.leave_claims = {u: c for u, c in self.view.leave_claims.items() if u in new}
        self.view.join_requests = {u: p for u, p in self.view.join_requests.items() if u not in new}
        what = m.change or "caught up from a later decision"
        text = f"topology version {m.version}: {what}; {len(new)} UAVs, edges {list(new.edges)}"
        out = self.view.event(now, "topology", text)
        was_member = self.view.member
        if self.view.me in new:
            if self.view.st.motion is Motion.HOLD and self.view.st.membership is Membership.MEMBER:
                # a change is decided at rest and flown by everyone
                self.view.st.apply(Input.RESUME)
            if self.view.joining:
                self.view.st.apply(Input.ADMITTED)
                self.view.join_aim = None
                out += self.view.event(now, "joined", f"UAV {self.view.me} joined Ẽ")
            return out
        if not was_member:
            return out
        why = self.view.leave_reason
        self.view.st.apply(Input.REMOVED)
        if why is not None:
            home = why in ("commanded", "battery")
            return [*out, Depart(f"left the swarm ({why})", fly_home=home)]
        # taken out of Ẽ without asking: a leave all the same, and nobody hovers forever
        self.view.leave_reason = "commanded"
        out += self.view.event(now, "removed", "taken out of Ẽ by the swarm; returning", "error")
        return [*out, Depart("removed from the swarm", fly_home=True)]

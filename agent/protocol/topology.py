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
from typing import Literal

from agent.errors import RemoteProtocolError
from agent.messages import Decision, JoinRequest, Leaving, Reconfigure
from agent.protocol.actions import Action, Depart, Fly, Hold, Leg, Publish
from agent.protocol.backing import Backing
from agent.protocol.decisions import build, legs_problem, problem
from agent.protocol.records import xy
from agent.protocol.states import HoldCause, Input, Membership, Motion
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

LeaveReason = Literal[
    "commanded", "battery", "autopilot", "operator", "failsafe", "disarmed", "altitude_loss"
]

LEAVE_REASONS: dict[str, LeaveReason] = {
    "commanded": "commanded",
    "battery": "battery",
    "autopilot": "autopilot",
    "operator": "operator",
    "failsafe": "failsafe",
    "disarmed": "disarmed",
    "altitude_loss": "altitude_loss",
}
"""Why a UAV may leave, as the wire spells it; the last four: the vehicle was taken over."""


class TopologyChanges(Backing):
    """Leaving, joining, recovering and reconfiguring, over the shared view."""

    # -- the coordinator's changes ----------------------------------------------------

    def at_rest(self, now: float) -> dict[int, Point] | None:
        """Every remaining member's reported position, if all are heard and standing still."""
        tm = self.cfg.timing
        moving = now < self.t_switch and not self.interrupted
        if moving or math.hypot(*self.velocity) > tm.rest_speed_m_s:
            return None
        out: dict[int, Point] = {self.me: self.position}
        for u in self.topo.ids:
            if u == self.me or u in self.gone:
                continue
            st = self.states.get(u)
            if (
                st is None
                or now - st.t > 1.0
                or not st.link_ok
                or st.version != self.version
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
                if a in pos and b in pos and a not in self.gone and b not in self.gone
            ),
            default=0.0,
        )
        return min(self.cfg.r_c, max(self.r_plan, longest + 1e-6))

    def move_times(
        self, now: float, starts: dict[int, Point], dests: dict[int, Point]
    ) -> tuple[float, float, float]:
        """A coordinator-planned move: longest leg (m), departure, and move time at v_max."""
        longest = max((math.dist(starts[u], dests[u]) for u in dests), default=0.0)
        return longest, now + self.cfg.timing.departure_lead_s, longest / self.cfg.v_max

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
        blocked = legs_problem(self.cfg, starts, dests)
        if blocked is not None:
            text = f"{change}: not flown, {blocked}; holding"
            return self._refuse_change(now, "change_blocked", text)
        longest, t_dep, t_move = self.move_times(now, starts, dests)
        t_switch = Profile(t_dep, longest, self.cfg.v_max, self.cfg.a_max).t_end
        d = build(
            self,
            self.new_round(),
            "topology",
            -1,
            move=(starts, dests, t_dep, t_move),
            plan_targets={} if longest > 0 else None,
            waiting=self.requeued() if longest > 0 else None,
            reason=reason,
            change=(new, t_switch, change),
        )
        return self.close(d, now)

    def close(self, d: Decision, now: float) -> list[Action]:
        """Close the open round with decision ``d`` — if it passes our own check before flying."""
        self.round = None
        why = problem(self, d, now)
        if why is None:
            return [Publish(d)]
        self.decide_after = now + 5.0
        return self.event(now, "decision_withheld", f"decision {d.r} not sent: {why}", "error")

    def _refuse_change(self, now: float, code: str, text: str) -> list[Action]:
        """A change that cannot be made now: say so (at most every few seconds) and hold on."""
        if now - self._change_refused_at < 5.0:
            return []
        self._change_refused_at = now
        return self.event(now, code, text, "error")

    def coord_complete(self, now: float, pos: dict[int, Point] | None = None) -> list[Action]:
        """Finish a change whose move a hold cut short, from where everyone stopped.

        The stops lie on the move's straight legs at a common fraction, so
        the rest of the way keeps the same old edges (Theorem 4); lost UAVs
        stay where they are.
        """
        pos = pos or self.at_rest(now)
        if pos is None:
            return []
        full = {**pos, **{u: p for u, p in self.gone.items() if u in self.topo}}
        dests = {v: (full[v] if v in self.gone else self.committed.dests[v]) for v in self.topo.ids}
        return self._change(
            now, self.topo, full, dests, f"{self.change_text} (completed)", "its move was held"
        )

    def coord_recover(self, now: float) -> list[Action]:
        """Alg. 5 for the lowest-id gone UAV, from the positions where everyone braked."""
        pos = self.at_rest(now)
        if pos is None:
            return []
        u = min(self.gone)
        full = {**pos, **self.gone}
        r = self._range_for(self.topo, full)
        try:
            rec = recover(self.topo, full, u, r_c=r, v_max=self.cfg.v_max, last=self.gone[u])
        except PlannerError as e:
            return self._refuse_change(now, "recovery_failed", f"recovery of UAV {u}: {e}")
        starts = {v: full[v] for v in rec.topology.ids}
        # another lost UAV cannot fly: it stays where it was (its edges are not watched)
        dests = {v: (full[v] if v in self.gone else p) for v, p in rec.positions.items()}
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
        u = min(self.join_requests)
        p = self.join_requests.pop(u)
        if u in self.topo:
            return self.event(now, "join_refused", f"UAV {u} is already a member", "warning")
        dests = dict(self.committed.dests)
        try:
            arrival = join(self.topo, dests, u, p, r_c=self.r_plan)
        except PlannerError as e:
            return self.event(now, "join_refused", f"UAV {u}: {e}", "warning")
        if arrival.parent is None or math.dist(pos[arrival.parent], p) > self.r_plan:
            return self.event(now, "join_refused", f"UAV {u}: its parent is out of range")
        dests[u] = p
        return self._change(
            now, arrival.topology, dests, dests, f"UAV {u} joined", f"leaf of {arrival.parent}"
        )

    def on_reconfigure(self, m: Reconfigure, now: float) -> list[Action]:
        """A request for a new topology Ẽ': checked now, carried out at rest."""
        if not self.is_coordinator or (m.request and m.request in self._requests_seen):
            return []
        if m.request:
            self._requests_seen.add(m.request)
        try:
            new = Topology(self.topo.ids, m.edges)
        except TopologyError as e:
            why = f"not a tree over the UAVs: {e}"
            return self.event(now, "reconfigure_refused", why, "warning")
        targets = xy(m.positions) if m.positions else None
        if targets is not None:
            if set(targets) != set(self.topo.ids):
                return self.event(
                    now, "reconfigure_refused", "positions must list every UAV", "warning"
                )
            outside = [u for u, p in targets.items() if not self.cfg.in_area(p)]
            bad = new.violations(targets, self.r_plan)
            if outside or bad:
                why = (
                    f"positions of {outside} lie outside the operating area"
                    if outside
                    else f"edge ({bad[0][0]}, {bad[0][1]}) is {bad[0][2]:.1f} m at the positions, "
                    f"over r_c - margin = {self.r_plan:g} m"
                )
                return self.event(now, "reconfigure_refused", why, "warning")
        self.reconfig = (new, targets, m.method)
        text = f"to edges {list(new.edges)} by {m.method}" + (
            ", then to the given positions" if targets else ""
        )
        return self.event(now, "reconfigure_accepted", text)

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
                self.topo,
                new,
                pos,
                r_c=self._range_for(self.topo, pos),
                v_max=self.cfg.v_max,
                method=how,
            )
        except PlannerError as e:
            return self.event(now, "reconfigure_refused", f"{method}: {e}", "error")
        blocked = legs_problem(self.cfg, pos, rc.at_switch)  # (coord_move checks the rest)
        if blocked is not None:
            why = f"{method}: its move is not routed around the obstacles: {blocked}"
            return self.event(now, "reconfigure_refused", why, "error")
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
        blocked = legs_problem(self.cfg, pos, dests)
        if blocked is not None:
            why = f"the move to the given positions is not routed around the obstacles: {blocked}"
            return self.event(now, "reconfigure_refused", why, "error")
        _, t_dep, t_move = self.move_times(now, pos, dests)
        d = build(
            self,
            self.new_round(),
            "committed",
            -1,
            move=(pos, dests, t_dep, t_move),
            plan_targets={},
            waiting=self.requeued(),
            reason="reconfiguration: to the given positions",
        )
        return self.close(d, now)

    # -- applying a change --------------------------------------------------------------

    def apply_topology(self, m: Decision, now: float) -> list[Action]:
        """A topology change: new members and edges, in force from ``m.t_switch``."""
        try:
            new = Topology(m.members, m.edges)
        except TopologyError as e:
            raise RemoteProtocolError(f"decision {m.r}: {e}") from None
        _ = new.hop_matrix  # now, not in the next round
        if (new.ids, new.edges) != (self.topo.ids, self.topo.edges):
            self.prev_topo = self.topo  # a completed change keeps the one it started from
        self.topo = new
        self.interrupted = False
        self.change_text = m.change.removesuffix(" (completed)")
        self.version, self.t_switch = m.version, m.t_switch
        self.gone = {u: p for u, p in self.gone.items() if u in new}
        self.leave_claims = {u: c for u, c in self.leave_claims.items() if u in new}
        self.join_requests = {u: p for u, p in self.join_requests.items() if u not in new}
        what = m.change or "caught up from a later decision"
        text = f"topology version {m.version}: {what}; {len(new)} UAVs, edges {list(new.edges)}"
        out = self.event(now, "topology", text)
        was_member = self.member
        if self.me in new:
            if self.st.motion is Motion.HOLD and self.st.membership is Membership.MEMBER:
                self.st.apply(Input.RESUME)  # a change is decided at rest and flown by everyone
            if self.joining:
                self.st.apply(Input.ADMITTED)
                self._join_aim = None
                out += self.event(now, "joined", f"UAV {self.me} joined Ẽ")
            return out
        if not was_member:
            return out
        why = self.leave_reason
        self.st.apply(Input.REMOVED)
        if why is not None:
            home = why in ("commanded", "battery")
            return [*out, Depart(f"left the swarm ({why})", fly_home=home)]
        # taken out of Ẽ without asking: a leave all the same, and nobody hovers forever
        self.leave_reason = "commanded"
        out += self.event(now, "removed", "taken out of Ẽ by the swarm; returning", "error")
        return [*out, Depart("removed from the swarm", fly_home=True)]

    # -- leaving -------------------------------------------------------------------------

    def leave(self, now: float, reason: str) -> list[Action]:
        """This UAV is to leave (``commanded``, ``battery``, ``autopilot``, ``operator``).

        A commanded leave waits for the running plan and round to end; the
        others go at once. The announcement repeats until the swarm's
        recovery decision takes this UAV out, or ``leave_timeout_s``.
        """
        if self.st.membership is not Membership.MEMBER or self.leave_reason is not None:
            return []
        self.leave_reason = reason
        return self.event(now, "leaving", f"UAV {self.me} leaves the swarm ({reason})", "warning")

    def leaving_tick(self, now: float) -> list[Action]:
        """Announce a leave when it is safe; go when the swarm has recovered or after a timeout."""
        if self.st.membership is Membership.LEFT or self.leave_reason is None:
            return []
        if self._leave_announced is None:
            if self.leave_reason == "commanded" and (
                self.part is not None or self.committed.running(now) or self.round is not None
            ):
                return []
            neighbours = self.topology_at(now).neighbors(self.me) if self.me in self.topo else ()
            reason = self.leave_reason
            self._leave_msg = Leaving(
                t=now,
                uav=self.me,
                x=self.position[0],
                y=self.position[1],
                reason=LEAVE_REASONS.get(reason, "commanded"),
                neighbours=[(v, self.cfg.uav(v).address) for v in neighbours],
            )
            self._leave_announced = now
            out: list[Action] = []
            self.st.apply(Input.LEAVE)
            commands = not self.released and reason not in ("autopilot", "operator", "land")
            if commands and self.st.can(Input.HOLD):
                out.append(Hold("leaving: stay at the announced position"))
                self.st.apply(Input.HOLD, HoldCause.FAULT)
            self.gone[self.me] = self.position
            self.part = None
            self.round = None  # a coordinator that leaves hands over: its successor aborts nothing
            return [*out, Publish(self._leave_msg)]
        if now - self._leave_announced > self.cfg.timing.leave_timeout_s:
            self.st.apply(Input.LEAVE_DONE)
            why = f"no recovery decision within {self.cfg.timing.leave_timeout_s:g} s; leaving"
            home = self.leave_reason in ("commanded", "battery")
            return [
                *self.event(now, "left", why, "warning"),
                Depart(f"left the swarm ({self.leave_reason})", home),
            ]
        if now - self._last_retransmit >= self.cfg.timing.retransmit_s and self._leave_msg:
            return [Publish(self._leave_msg)]
        return []

    def on_leaving(self, m: Leaving, now: float) -> list[Action]:
        """A leave heard: it counts once the leaver's own state confirms it (or it is lost)."""
        if m.uav == self.me:
            if self.leave_reason is None:
                text = f"a leaving message names UAV {self.me}, which is not leaving"
                return self.event(now, "forged_leave", text, "warning")
            return []
        if m.uav in self.gone or m.uav not in self.topo:
            return []
        if not (self.plausible(m.x, m.y)):
            raise RemoteProtocolError(f"leaving of UAV {m.uav} at an implausible position")
        self.leave_claims[m.uav] = (m, self.leave_claims.get(m.uav, (m, now))[1])  # first heard
        return []

    # -- joining -------------------------------------------------------------------------

    def _rendezvous(self) -> Point:
        """Where a joining UAV waits: half the planning range from the nearest member."""
        dests = self.committed.dests
        here = self.position
        nearest = min(dests, key=lambda u: (math.dist(dests[u], here), u))
        p = dests[nearest]
        d = math.dist(p, here)
        reach = 0.5 * self.r_plan
        if d <= reach:
            return here
        return (p[0] + reach * (here[0] - p[0]) / d, p[1] + reach * (here[1] - p[1]) / d)

    def joining_tick(self, now: float) -> list[Action]:
        """Fly to the rendezvous, then ask to join until admitted."""
        if not self.joining or self.st.motion not in (Motion.READY, Motion.MOVING):
            return []
        if self._joining_since is None:
            self._joining_since = now  # in the air, at the waiting point
            return []
        if now - self._joining_since < 2.5 and self.committed.r == 0:
            return []  # the coordinator repeats its decision every 2 s: learn the swarm first
        aim = self._rendezvous()
        out: list[Action] = []
        if self._join_aim is None or math.dist(aim, self._join_aim) > 1.0:
            blocked = legs_problem(self.cfg, {self.me: self.position}, {self.me: aim})
            if blocked is not None:  # not routed: wait where we are, and say so now and then
                return self._refuse_change(now, "join_blocked", f"not flown: {blocked}")
            self._join_aim = aim
            d = math.dist(self.position, aim)
            if d > 0.5:
                v = self.cfg.v_max
                self.leg = Leg(self.position, aim, Profile(now + 0.2, d, v, self.cfg.a_max))
                out.append(Fly(self.leg))
        tm = self.cfg.timing
        arrived = math.dist(self.position, self._join_aim) <= tm.arrival_tolerance_m
        still = math.hypot(*self.velocity) <= tm.rest_speed_m_s
        if arrived and still and now - self._join_sent >= 4 * tm.retransmit_s:
            self._join_sent = now
            out.append(
                Publish(JoinRequest(t=now, uav=self.me, x=self.position[0], y=self.position[1]))
            )
        return out

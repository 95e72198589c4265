"""This UAV's own way out of Ẽ and into it (paper §5): its leave and its join.

A leaving UAV announces itself (``Leaving``, repeated) and keeps its place
until the swarm's recovery decision, or ``leave_timeout_s``; only then does
it depart. A joining UAV flies to a rendezvous beside a member, at rest asks
to join (``JoinRequest``) and becomes a member with the coordinator's
decision (:meth:`.topology.TopologyChanges.apply_topology`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from agent.errors import RemoteProtocolError
from agent.messages import JoinRequest, Leaving
from agent.protocol.actions import Action, Depart, Fly, Hold, Leg, Publish
from agent.protocol.checks import legs_problem
from agent.protocol.states import HoldCause, Input, Membership, Motion
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from planner import Point
from planner.ulmc import Profile

__all__ = ["LEAVE_REASONS", "OwnMembership"]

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


@dataclass(eq=False, repr=False)
class OwnMembership:
    """Leaving and joining, this UAV's own: announced, waited for, flown."""

    view: SwarmView
    changes: TopologyChanges

    def __post_init__(self) -> None:
        self._leave_announced: float | None = None
        self._leave_msg: Leaving | None = None
        self._joining_since: float | None = None
        self._join_sent = -math.inf

    # -- leaving -------------------------------------------------------------------------

    def leave(self, now: float, reason: str) -> list[Action]:
        """This UAV is to leave (``commanded``, ``battery``, ``autopilot``, ``operator``).

        A commanded leave waits for the running plan and round to end; the
        others go at once. The announcement repeats until the swarm's
        recovery decision takes this UAV out, or ``leave_timeout_s``.
        """
        if self.view.st.membership is not Membership.MEMBER or self.view.leave_reason is not None:
            return []
        self.view.leave_reason = reason
        return self.view.event(
            now, "leaving", f"UAV {self.view.me} leaves the swarm ({reason})", "warning"
        )

    def leaving_tick(self, now: float) -> list[Action]:
        """Announce a leave when it is safe; go when the swarm has recovered or after a timeout."""
        if self.view.st.membership is Membership.LEFT or self.view.leave_reason is None:
            return []
        if self._leave_announced is None:
            if self.view.leave_reason == "commanded" and (
                self.view.part is not None
                or self.view.committed.running(now)
                or self.view.round is not None
            ):
                return []
            neighbours = (
                self.view.topology_at(now).neighbors(self.view.me)
                if self.view.me in self.view.topo
                else ()
            )
            reason = self.view.leave_reason
            self._leave_msg = Leaving(
                t=now,
                uav=self.view.me,
                x=self.view.position[0],
                y=self.view.position[1],
                reason=LEAVE_REASONS.get(reason, "commanded"),
                neighbours=[(v, self.view.cfg.uav(v).address) for v in neighbours],
            )
            self._leave_announced = now
            out: list[Action] = []
            self.view.st.apply(Input.LEAVE)
            commands = reason not in ("autopilot", "operator", "land")  # released: cannot hold
            if commands and self.view.st.can(Input.HOLD):
                out.append(Hold("leaving: stay at the announced position"))
                self.view.st.apply(Input.HOLD, HoldCause.FAULT)
            self.view.gone[self.view.me] = self.view.position
            self.view.part = None
            # a coordinator that leaves hands over: its successor aborts nothing
            self.view.round = None
            return [*out, Publish(self._leave_msg)]
        if now - self._leave_announced > self.view.cfg.timing.leave_timeout_s:
            self.view.st.apply(Input.LEAVE_DONE)
            why = f"no recovery decision within {self.view.cfg.timing.leave_timeout_s:g} s; leaving"
            home = self.view.leave_reason in ("commanded", "battery")
            return [
                *self.view.event(now, "left", why, "warning"),
                Depart(f"left the swarm ({self.view.leave_reason})", home),
            ]
        if now - self.view.last_retransmit >= self.view.cfg.timing.retransmit_s and self._leave_msg:
            return [Publish(self._leave_msg)]
        return []

    def on_leaving(self, m: Leaving, now: float) -> list[Action]:
        """A leave heard: it counts once the leaver's own state confirms it (or it is lost)."""
        if m.uav == self.view.me:
            if self.view.leave_reason is None:
                text = f"a leaving message names UAV {self.view.me}, which is not leaving"
                return self.view.event(now, "forged_leave", text, "warning")
            return []
        if m.uav in self.view.gone or m.uav not in self.view.topo:
            return []
        if not (self.view.plausible(m.x, m.y)):
            raise RemoteProtocolError(f"leaving of UAV {m.uav} at an implausible position")
        first_heard = self.view.leave_claims.get(m.uav, (m, now))[1]
        self.view.leave_claims[m.uav] = (m, first_heard)
        return []

    # -- joining -------------------------------------------------------------------------

    def _rendezvous(self) -> Point:
        """Where a joining UAV waits: half the planning range from the nearest member."""
        dests = self.view.committed.dests
        here = self.view.position
        nearest = min(dests, key=lambda u: (math.dist(dests[u], here), u))
        p = dests[nearest]
        d = math.dist(p, here)
        reach = 0.5 * self.view.r_plan
        if d <= reach:
            return here
        return (p[0] + reach * (here[0] - p[0]) / d, p[1] + reach * (here[1] - p[1]) / d)

    def joining_tick(self, now: float) -> list[Action]:
        """Fly to the rendezvous, then ask to join until admitted."""
        if not self.view.joining or self.view.st.motion not in (Motion.READY, Motion.MOVING):
            return []
        if self._joining_since is None:
            self._joining_since = now  # in the air, at the waiting point
            return []
        if now - self._joining_since < 2.5 and self.view.committed.r == 0:
            return []  # the coordinator repeats its decision every 2 s: learn the swarm first
        aim = self._rendezvous()
        out: list[Action] = []
        if self.view.join_aim is None or math.dist(aim, self.view.join_aim) > 1.0:
            blocked = legs_problem(
                self.view.cfg, {self.view.me: self.view.position}, {self.view.me: aim}
            )
            if blocked is not None:  # not routed: wait where we are, and say so now and then
                return self.changes.refuse_change(now, "join_blocked", f"not flown: {blocked}")
            self.view.join_aim = aim
            d = math.dist(self.view.position, aim)
            if d > 0.5:
                v = self.view.cfg.v_max
                self.view.leg = Leg(
                    self.view.position, aim, Profile(now + 0.2, d, v, self.view.cfg.a_max)
                )
                out.append(Fly(self.view.leg))
        tm = self.view.cfg.timing
        arrived = math.dist(self.view.position, self.view.join_aim) <= tm.arrival_tolerance_m
        still = math.hypot(*self.view.velocity) <= tm.rest_speed_m_s
        if arrived and still and now - self._join_sent >= 4 * tm.retransmit_s:
            self._join_sent = now
            out.append(
                Publish(
                    JoinRequest(
                        t=now, uav=self.view.me, x=self.view.position[0], y=self.view.position[1]
                    )
                )
            )
        return out

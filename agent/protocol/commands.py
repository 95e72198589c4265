"""The ground station's commands: hold, resume, land, return home, leave, take off.

A hold is the operator's (only ``resume`` ends it); ``resume`` plans the
swarm's restart from where everyone stands, once every edge is back within
range; ``land`` and ``rtl`` for one UAV are a leave (Alg. 5 runs), for the
whole swarm its end (every open target gets a final status).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.messages import Command
from agent.protocol.actions import Action, Land, Launch
from agent.protocol.backing import Backing
from agent.protocol.coordinator import Coordinator
from agent.protocol.decisions import build
from agent.protocol.membership import OwnMembership
from agent.protocol.rounds import Rounds
from agent.protocol.states import HoldCause, Input, Membership, Motion
from agent.protocol.targets import Targets
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView

__all__ = ["Commands"]


@dataclass(eq=False, repr=False)
class Commands:
    """What the ground station commands, to the whole swarm or to this UAV."""

    view: SwarmView
    backing: Backing
    queue: Targets
    changes: TopologyChanges
    own: OwnMembership
    rounds: Rounds
    coord: Coordinator

    def on_command(self, m: Command, now: float) -> list[Action]:
        if m.uav is not None and m.uav != self.view.me:
            self.view.check_known(m.uav, "command")
            return []
        if m.cmd == "hold":
            return self.coord.hold(now, "hold commanded", HoldCause.OPERATOR)
        if m.cmd == "resume":
            return self.resume(now)
        if m.cmd == "leave":
            return self.own.leave(now, "commanded")
        if m.cmd == "takeoff":
            if self.view.st.motion is not Motion.STANDBY:
                return self.view.event(
                    now, "command", f"takeoff ignored in {self.view.phase.value}"
                )
            if self.view.cfg.autostart or self.view.joining:
                return self.view.event(now, "command", "takeoff ignored: this UAV launches itself")
            if self.view.clock_off is not None:
                self.view.clock_said = -math.inf  # the operator asked: always answered
                return self.view.clock_refusal(now, "takeoff refused")
            if not self.view.link_ok:
                return self.view.event(
                    now, "command", "takeoff refused: the autopilot link is lost"
                )
            self.view.st.apply(Input.LAUNCH)
            return [Launch(), *self.view.event(now, "takeoff", f"UAV {self.view.me} launching")]
        return self._land(m, now)

    def _land(self, m: Command, now: float) -> list[Action]:
        """Land or return home: alone, a leave (Alg. 5 runs); all together, the swarm's end."""
        home = m.cmd == "rtl"
        what = "returning to launch" if home else "landing"
        out: list[Action] = []
        if m.uav is not None and self.view.st.membership is Membership.MEMBER:
            self.view.leave_reason = "land"  # announced at once, and no hold: the operator's move
            out += self.view.event(now, "leaving", f"UAV {self.view.me} leaves the swarm ({what})")
            out += self.own.leaving_tick(now)
        elif m.uav is None and self.view.is_coordinator:
            if self.view.round is not None:
                out += self.rounds.abort(now, f"the swarm is {what}")
            out += self.queue.give_up_all(now, f"the swarm is {what}")
        if self.view.st.can(Input.LAND):
            self.view.st.apply(Input.LAND)
        return [*out, Land(f"{what} commanded", home)]

    def resume(self, now: float, *, auto: bool = False) -> list[Action]:
        """Leave a hold: the swarm stands where it braked; that becomes the committed state.

        The operator's ``resume`` needs every member heard and every edge
        within r_c; a fault hold resumes by itself (``auto``) only with every
        member heard just now, with its autopilot, and every edge back where
        a plan leaves it (:attr:`.view.SwarmView.r_settled`).
        """
        if (
            self.view.st.motion is not Motion.HOLD
            or self.view.st.membership is not Membership.MEMBER
        ):
            if self.view.st.motion is Motion.LINK_LOST and not auto:
                return self.view.event(
                    now, "resume_refused", "the autopilot link is lost", "warning"
                )
            return []
        if (
            ahead := self.backing.ahead()
        ):  # we missed a decision: a plan of ours would split the swarm
            if auto:
                return []
            why = f"UAV(s) {ahead} fly a later topology version; waiting for its decision"
            return self.view.event(now, "resume_refused", why, "warning")
        here = {u: (s.x, s.y) for u, s in self.view.states.items() if u in self.view.topo}
        here[self.view.me] = self.view.position
        in_force = [e for e in self.view.topology_at(now).edges if set(e) <= set(here)]
        # a change's move cut short goes on along its legs, which keep every edge it starts from
        limit = self.view.r_settled if auto and not self.view.interrupted else self.view.cfg.r_c
        if set(here) != set(self.view.topo.ids) or any(
            math.dist(here[a], here[b]) > limit + 1e-6 for a, b in in_force
        ):
            if auto:
                return []
            return self.view.event(
                now, "resume_refused", "not every UAV is heard, or an edge is over r_c", "warning"
            )
        self.view.st.apply(Input.RESUME)
        out = self.view.event(
            now, "resumed", "the fault has cleared" if auto else "resume commanded"
        )
        if not self.view.is_coordinator:
            return out
        if self.view.interrupted:  # the change's move goes on from here
            return out + self.changes.coord_complete(now, here)
        self.view.round = None
        d = build(
            self.view,
            self.view.new_round(),
            "committed",
            -1,
            move=(here, here, now, 0.0),
            plan_targets={},
            waiting=self.view.requeued(),
        )
        return out + self.queue.close(d, now)

"""Every UAV's part of a round: run its TPUB frame, fly what was decided.

A UAV checks the round's self-contained start, runs its side of distributed
TP3 (:class:`agent.tpub.TpubRunner`; the round names the root, which starts
it) and then flies the decision — but only after checking it itself
(:func:`agent.protocol.checks.problem`, and its own destination against
its TP3 frame's, and a route's last leg against the TP3 frame of the round
that started the route): a decision it cannot trust is refused with an event
and an alarm, and the UAV holds. It sends no bids: the coordinator computes them
from the round's messages (``docs/interpretations.md``, "Bids without a
round trip").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Decision,
    HelpReply,
    HelpRequest,
    RoundStart,
    Tp3Done,
)
from agent.protocol.actions import Action, Fly, Publish, Send
from agent.protocol.checks import problem
from agent.protocol.coordinator import Coordinator
from agent.protocol.decisions import blend_of
from agent.protocol.records import Committed, Part, Target, xy
from agent.protocol.states import Membership
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from agent.tpub import TpubRunner
from planner import Point, coverage
from planner.ulmc import Profile

__all__ = ["Participant"]


@dataclass(eq=False, repr=False)
class Participant:
    """One UAV's part in every round, and the decisions it applies."""

    view: SwarmView
    coord: Coordinator
    changes: TopologyChanges

    def __post_init__(self) -> None:
        self.route_end: tuple[int, Point] | None = None
        """Where our TP3 frame put us for the target a route is being flown to (``.motions``)."""
        self.applied_at = -math.inf  # when we applied the decision we fly

    def on_round_start(self, m: RoundStart, now: float) -> list[Action]:
        """A round opens: prepare the TPUB frame; the root starts TP3."""
        if self.view.st.membership is not Membership.MEMBER or self.view.leave_reason is not None:
            return []  # outside Ẽ, or on the way out: no part in rounds
        if (
            self.view.part is not None and self.view.part.start.r >= m.r
        ) or m.r <= self.view.committed.r:
            return []  # a repeat, or already decided
        if self.view.committed.r < m.after:
            return []  # the decision it builds on has not reached us yet; both are repeated
        if not self.view.link_ok or self.view.held:
            return []  # without an autopilot, or braked, we do not plan
        if m.version != self.view.version:
            raise RemoteProtocolError(
                f"round {m.r} plans under topology version {m.version}, ours is {self.view.version}"
            )
        if m.root not in self.view.topo:
            raise RemoteProtocolError(f"round {m.r}: root {m.root} is not a member")
        base = xy(m.base)
        if set(base) != set(self.view.topo.ids) or len(base) != len(m.base):
            raise RemoteProtocolError(f"round {m.r}: base does not list every UAV once")
        for tid, x, y in [(m.target_id, m.tx, m.ty), *m.existing, *m.plan_targets]:
            if not self.view.cfg.in_area((x, y)):
                raise RemoteProtocolError(f"round {m.r}: target {tid} lies outside the area")
        if any(not self.view.cfg.in_area(p) for p in base.values()):
            raise RemoteProtocolError(f"round {m.r}: a base position lies outside the area")
        self.view.next_round = max(self.view.next_round, m.r + 1)
        if m.target_id not in self.view.targets:
            self.view.targets[m.target_id] = Target(
                m.target_id, m.tx, m.ty, len(self.view.targets) + 1
            )
        # The target stays pending here until the decision: should the coordinator die
        # mid-round, its successor still has it.
        mine = coverage(base, xy(m.existing), self.view.cfg.r_cover)[
            self.view.me
        ]  # as planner.tp3 finds it
        tau = (m.tx, m.ty)
        runner = TpubRunner(
            m.r,
            self.view.me,
            self.view.topo,
            base,
            mine,
            tau,
            r_plan=self.view.r_plan,
            r_s=self.view.cfg.r_cover,
            obstacles=self.view.cfg.obstacles,
        )
        self.view.part = Part(m, runner)
        if m.root == self.view.me:
            return self._tpub_out(runner.start_root())
        return []

    def on_help(self, m: HelpRequest, now: float) -> list[Action]:
        """A neighbour asks us to approach (TPUB)."""
        if m.dst != self.view.me:
            return []
        if (
            m.src not in self.view.topo.neighbors(self.view.me)
            if self.view.me in self.view.topo
            else True
        ):
            raise RemoteProtocolError(f"help request from UAV {m.src}, which is not a neighbour")
        if not (self.view.plausible(m.aim_x, m.aim_y) and self.view.plausible(m.src_x, m.src_y)):
            raise RemoteProtocolError(f"help request from UAV {m.src} with implausible points")
        p = self.view.part
        if p is None or p.start.r != m.r:
            return []  # the round start will come first (it is repeated)
        return self._tpub_out(p.runner.on_request(m))

    def on_help_reply(self, m: HelpReply, now: float) -> list[Action]:
        """A helper answers our request (TPUB)."""
        p = self.view.part
        if m.dst != self.view.me or p is None or p.start.r != m.r:
            return []
        if not self.view.plausible(m.x, m.y) or not all(
            self.view.plausible(x, y) for _, x, y in m.dests
        ):
            raise RemoteProtocolError(f"help reply from UAV {m.src} at an implausible point")
        return self._tpub_out(p.runner.on_reply(m))

    def _tpub_out(self, msgs: list[HelpRequest | HelpReply | Tp3Done]) -> list[Action]:
        out: list[Action] = []
        for msg in msgs:
            if isinstance(msg, Tp3Done):
                out.append(Publish(msg))
            else:
                out.append(Send(msg.dst, msg))
        return out

    def on_tp3_done(self, m: Tp3Done, now: float) -> list[Action]:
        """TP3 ended at the root: the coordinator decides on it (nobody else needs it)."""
        if (
            self.view.round is not None
            and self.view.is_coordinator
            and self.view.round.start.r == m.r
        ):
            return self.coord.coord_tp3(m, now)
        return []

    def on_decision(self, m: Decision, now: float) -> list[Action]:
        """A decision: checked, then applied (and flown, unless held)."""
        if m.r <= self.view.committed.r and m.version <= self.view.version:
            return []  # (a later topology wins even at a round number we used: a healed split)
        if m.version < self.view.version:
            raise RemoteProtocolError(
                f"decision {m.r} is for topology version {m.version}; ours is {self.view.version}"
            )
        why = problem(self.view, m, now) or self._not_my_tp3(m) or self._not_my_route_end(m)
        if why is None and self.view.clock_off is not None:
            why = f"this UAV's clock is off: {self.view.clock_off}"
        if why is not None:
            return self.refuse_plan(now, f"decision {m.r} refused: {why}")
        members = set(m.members) if m.version > 0 else set(self.view.cfg.topology.ids)
        dests, starts = xy(m.dests), xy(m.starts)
        out = self.changes.apply_topology(m, now) if m.version > self.view.version else []
        c = self.view.committed
        v, a = self.view.cfg.v_max, self.view.cfg.a_max
        profile = Profile(m.t_dep, m.t_move * v, v, a, m.v0)  # (problem() built it already)
        blend = blend_of(m, v_max=v, a_max=a)
        if (m.t_dep, m.t_move, starts, dests) == (c.t_dep, c.t_move, c.starts, c.dests):
            before = c.before  # the same plan, repeated by a decision that changed nothing
        elif m.t_brake > 0 and c.before is not None and m.t_brake <= c.t_dep:
            before = c.before  # still braking to the stop the replaced plan departed from
        elif m.t_brake > 0 and set(c.starts) >= members and set(c.dests) >= members:
            before = c.braked(m.t_brake)  # the running plan stops, then this one starts
        elif (
            blend is None
            and c.running(now)
            and not c.running(m.t_dep)
            and members <= set(c.starts) & set(c.dests)
        ):
            # the running plan comes to rest where this one starts, before it departs: it
            # is flown out (its setpoints, not a jump to its end); what it flew before is over
            before = c if c.before is None or now < c.t_dep else replace(c, before=None)
        else:
            before = None
        for tid, x, y in [*m.plan_targets, *m.waiting]:
            if tid not in self.view.targets:  # accepted while we were not listening: learnt here
                seq = max([0] + [t.seq for t in self.view.targets.values()]) + 1
                self.view.targets[tid] = Target(tid, x, y, seq)
        self.view.committed = Committed(
            m.r,
            dests,
            starts,
            m.t_dep,
            m.t_move,
            profile,
            xy(m.plan_targets),
            list(m.waiting),
            before,
            m.t_brake,
            blend,
        )
        if c.running(now):
            # no target falls between two plans: one the replaced plan was still to cover,
            # that this decision neither plans nor keeps waiting, is planned again, first
            kept = {w[0] for w in (*m.plan_targets, *m.waiting)}
            for tid in c.plan_targets:
                lost = tid not in kept and tid not in self.view.final and tid in self.view.targets
                if lost and tid not in self.view.covered_reported and tid not in self.view.pending:
                    self.view.pending.insert(0, tid)
        self.view.next_round = max(self.view.next_round, m.r + 1)
        self.applied_at = now
        moved = (starts, dests) != (c.starts, c.dests)
        if (
            self.view.part is not None
            and self.view.part.start.r == m.r
            and m.outcome == "deferred"
            and moved
        ):
            # a route's first leg: its last leg must bring us where our frame did
            self.route_end = (m.target_id, self.view.part.runner.dest)
        elif m.outcome == "committed" and self.route_end and self.route_end[0] == m.target_id:
            self.route_end = None
        if self.view.part is not None and self.view.part.start.r <= m.r:
            self.view.part = None  # a late decision must not end a newer round
        if m.target_id in self.view.pending:
            self.view.pending.remove(m.target_id)
        if self.view.is_coordinator:
            self.coord.remember_decision(m, now)
        if not self.view.member or self.view.me not in self.view.committed.dests:
            return out
        leg = self.view.committed.leg(self.view.me)
        if leg == self.view.leg:
            return out
        # Every decision carries the running plan, so a missed commit is caught up here.
        self.view.leg = leg
        return out if self.view.held else [*out, Fly(leg)]

    def _not_my_route_end(self, m: Decision) -> str | None:
        """Why a route's last leg (a committed decision of no round of ours) ends elsewhere."""
        p, end = self.view.part, self.route_end
        if end is None or m.outcome != "committed" or m.target_id != end[0]:
            return None
        if p is not None and p.start.r == m.r:
            return None  # a round of ours: its own frame is the reference (_not_my_tp3)
        mine = xy(m.dests).get(self.view.me)
        if mine is not None and math.dist(mine, end[1]) > 1e-6:
            return f"its route ends UAV {self.view.me} at {mine}, its TP3 at {end[1]}"
        return None

    def _not_my_tp3(self, m: Decision) -> str | None:
        """Why a round's decision does not send us where our own TP3 frame did, or None.

        The root reports every destination (``Tp3Done.dests``); ours came up
        the tree from our frame, so a decision of our round must carry it
        unchanged.
        """
        p = self.view.part
        if p is None or p.start.r != m.r or m.outcome != "committed":
            return None
        mine = xy(m.dests).get(self.view.me)
        if mine is not None and mine != p.runner.dest:
            return f"it sends UAV {self.view.me} to {mine}, its TP3 to {p.runner.dest}"
        return None

    def refuse_plan(self, now: float, why: str) -> list[Action]:
        """A plan this agent will not fly: say so, alarm the swarm and hold."""
        out: list[Action] = [*self.view.event(now, "decision_refused", why, "error")]
        if self.view.member:
            out.append(Publish(Alarm(t=now, uav=self.view.me, kind="bad_plan")))
            out += self.coord.hold(now, why)
        return out

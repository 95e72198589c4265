"""Every UAV's part of a round: run its TPUB frame, fly what was decided.

A UAV checks the round's self-contained start, runs its side of distributed
TP3 (:class:`agent.tpub.TpubRunner`; the round names the root, which starts
it) and then flies the decision — but only after checking it itself
(:func:`agent.protocol.decisions.problem`, and its own destination against
its TP3 frame's, and a route's last leg against the TP3 frame of the round
that started the route): a decision it cannot trust is refused with an event
and an alarm, and the UAV holds. It sends no bids: the coordinator computes them
from the round's messages (``docs/interpretations.md``, "Bids without a
round trip").
"""

from __future__ import annotations

import math
from dataclasses import replace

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
from agent.protocol.coordinator import Coordinator
from agent.protocol.decisions import blend_of, problem
from agent.protocol.records import Committed, Part, Target, xy
from agent.protocol.states import Membership
from agent.tpub import TpubRunner
from planner import Point, coverage
from planner.ulmc import Profile

__all__ = ["Participant"]


class Participant(Coordinator):
    """One UAV's part in every round, and the decisions it applies."""

    route_end: tuple[int, Point] | None = None
    """Where our TP3 frame put us for the target a route is being flown to (``.motions``)."""

    def on_round_start(self, m: RoundStart, now: float) -> list[Action]:
        """A round opens: prepare the TPUB frame; the root starts TP3."""
        if self.st.membership is not Membership.MEMBER or self.leave_reason is not None:
            return []  # outside Ẽ, or on the way out: no part in rounds
        if (self.part is not None and self.part.start.r >= m.r) or m.r <= self.committed.r:
            return []  # a repeat, or already decided
        if self.committed.r < m.after:
            return []  # the decision it builds on has not reached us yet; both are repeated
        if not self.link_ok or self.held:
            return []  # without an autopilot, or braked, we do not plan
        if m.version != self.version:
            raise RemoteProtocolError(
                f"round {m.r} plans under topology version {m.version}, ours is {self.version}"
            )
        if m.root not in self.topo:
            raise RemoteProtocolError(f"round {m.r}: root {m.root} is not a member")
        base = xy(m.base)
        if set(base) != set(self.topo.ids) or len(base) != len(m.base):
            raise RemoteProtocolError(f"round {m.r}: base does not list every UAV once")
        for tid, x, y in [(m.target_id, m.tx, m.ty), *m.existing, *m.plan_targets]:
            if not self.cfg.in_area((x, y)):
                raise RemoteProtocolError(f"round {m.r}: target {tid} lies outside the area")
        if any(not self.cfg.in_area(p) for p in base.values()):
            raise RemoteProtocolError(f"round {m.r}: a base position lies outside the area")
        self.next_round = max(self.next_round, m.r + 1)
        if m.target_id not in self.targets:
            self.targets[m.target_id] = Target(m.target_id, m.tx, m.ty, len(self.targets) + 1)
        # The target stays pending here until the decision: should the coordinator die
        # mid-round, its successor still has it.
        mine = coverage(base, xy(m.existing), self.cfg.r_cover)[self.me]  # as planner.tp3 finds it
        tau = (m.tx, m.ty)
        runner = TpubRunner(
            m.r,
            self.me,
            self.topo,
            base,
            mine,
            tau,
            r_plan=self.r_plan,
            r_s=self.cfg.r_cover,
            obstacles=self.cfg.obstacles,
        )
        self.part = Part(m, runner)
        if m.root == self.me:
            return self._tpub_out(runner.start_root())
        return []

    def on_help(self, m: HelpRequest, now: float) -> list[Action]:
        """A neighbour asks us to approach (TPUB)."""
        if m.dst != self.me:
            return []
        if m.src not in self.topo.neighbors(self.me) if self.me in self.topo else True:
            raise RemoteProtocolError(f"help request from UAV {m.src}, which is not a neighbour")
        if not (self.plausible(m.aim_x, m.aim_y) and self.plausible(m.src_x, m.src_y)):
            raise RemoteProtocolError(f"help request from UAV {m.src} with implausible points")
        p = self.part
        if p is None or p.start.r != m.r:
            return []  # the round start will come first (it is repeated)
        return self._tpub_out(p.runner.on_request(m))

    def on_help_reply(self, m: HelpReply, now: float) -> list[Action]:
        """A helper answers our request (TPUB)."""
        p = self.part
        if m.dst != self.me or p is None or p.start.r != m.r:
            return []
        if not self.plausible(m.x, m.y) or not all(self.plausible(x, y) for _, x, y in m.dests):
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
        if self.round is not None and self.is_coordinator and self.round.start.r == m.r:
            return self.coord_tp3(m, now)
        return []

    def on_decision(self, m: Decision, now: float) -> list[Action]:
        """A decision: checked, then applied (and flown, unless held)."""
        if m.r <= self.committed.r and m.version <= self.version:
            return []  # (a later topology wins even at a round number we used: a healed split)
        if m.version < self.version:
            raise RemoteProtocolError(
                f"decision {m.r} is for topology version {m.version}; ours is {self.version}"
            )
        why = problem(self, m, now) or self._not_my_tp3(m) or self._not_my_route_end(m)
        if why is None and self.clock_off is not None:
            why = f"this UAV's clock is off: {self.clock_off}"
        if why is not None:
            return self.refuse_plan(now, f"decision {m.r} refused: {why}")
        members = set(m.members) if m.version > 0 else set(self.cfg.topology.ids)
        dests, starts = xy(m.dests), xy(m.starts)
        out = self.apply_topology(m, now) if m.version > self.version else []
        c = self.committed
        v, a = self.cfg.v_max, self.cfg.a_max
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
            if tid not in self.targets:  # accepted while we were not listening: learnt here
                seq = max([0] + [t.seq for t in self.targets.values()]) + 1
                self.targets[tid] = Target(tid, x, y, seq)
        self.committed = Committed(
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
                lost = tid not in kept and tid not in self.final and tid in self.targets
                if lost and tid not in self.covered_reported and tid not in self.pending:
                    self.pending.insert(0, tid)
        self.next_round = max(self.next_round, m.r + 1)
        self.applied_at = now
        moved = (starts, dests) != (c.starts, c.dests)
        if self.part is not None and self.part.start.r == m.r and m.outcome == "deferred" and moved:
            # a route's first leg: its last leg must bring us where our frame did
            self.route_end = (m.target_id, self.part.runner.dest)
        elif m.outcome == "committed" and self.route_end and self.route_end[0] == m.target_id:
            self.route_end = None
        if self.part is not None and self.part.start.r <= m.r:
            self.part = None  # a late decision must not end a newer round
        if m.target_id in self.pending:
            self.pending.remove(m.target_id)
        if self.is_coordinator:
            self.remember_decision(m, now)
        if not self.member or self.me not in self.committed.dests:
            return out
        leg = self.committed.leg(self.me)
        if leg == self.leg:
            return out
        # Every decision carries the running plan, so a missed commit is caught up here.
        self.leg = leg
        return out if self.held else [*out, Fly(leg)]

    def _not_my_route_end(self, m: Decision) -> str | None:
        """Why a route's last leg (a committed decision of no round of ours) ends elsewhere."""
        p, end = self.part, self.route_end
        if end is None or m.outcome != "committed" or m.target_id != end[0]:
            return None
        if p is not None and p.start.r == m.r:
            return None  # a round of ours: its own frame is the reference (_not_my_tp3)
        mine = xy(m.dests).get(self.me)
        if mine is not None and math.dist(mine, end[1]) > 1e-6:
            return f"its route ends UAV {self.me} at {mine}, its TP3 at {end[1]}"
        return None

    def _not_my_tp3(self, m: Decision) -> str | None:
        """Why a round's decision does not send us where our own TP3 frame did, or None.

        The root reports every destination (``Tp3Done.dests``); ours came up
        the tree from our frame, so a decision of our round must carry it
        unchanged.
        """
        p = self.part
        if p is None or p.start.r != m.r or m.outcome != "committed":
            return None
        mine = xy(m.dests).get(self.me)
        if mine is not None and mine != p.runner.dest:
            return f"it sends UAV {self.me} to {mine}, its TP3 to {p.runner.dest}"
        return None

    def refuse_plan(self, now: float, why: str) -> list[Action]:
        """A plan this agent will not fly: say so, alarm the swarm and hold."""
        out: list[Action] = [*self.event(now, "decision_refused", why, "error")]
        if self.member:
            out.append(Publish(Alarm(t=now, uav=self.me, kind="bad_plan")))
            out += self.hold(now, why)
        return out

"""How a round ends: the ULMC bids, the motion planned off the call, and the decision.

On the root's ``tp3_done`` the coordinator computes every UAV's ULMC bid
(:meth:`Rounds._ulmc_bids`) and asks for the motion into the new plan — a
blend, braking first, a route around the obstacles (:class:`.motions.
MoveJob`) — as a job its adapter runs off the protocol's call
(:class:`~.actions.Compute`). The result comes back with a fresh clock
(:meth:`Rounds.coord_computed`): the decision goes out only while its
departure is still ahead by the whole lead (``docs/interpretations.md``,
"A departure from a fresh clock"). Every other end of a round —
``deferred``, ``given_up``, ``aborted`` — is decided here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from agent.messages import TargetStatus
from agent.protocol.actions import Action, Compute, Log, Publish
from agent.protocol.decisions import Outcome, build
from agent.protocol.motions import Move, MoveJob, Pending, RouteLegs, first_leg, switch
from agent.protocol.records import xy
from agent.protocol.states import Motion
from agent.protocol.targets import MAX_ATTEMPTS, Targets
from agent.protocol.view import SwarmView
from planner import Point
from planner.blend import Blend

__all__ = ["MAX_ATTEMPTS", "PLAN_HEADROOM", "PLAN_TRIES", "Rounds"]


PLAN_TRIES = 3
"""Jobs a round asks for its motion before it brakes into the plan instead (planned inline)."""

PLAN_HEADROOM = 1.5
"""A departure leaves this many times the latest planning time ahead (:attr:`Rounds.plan_s`):
room for the next job to run as long, and some."""


@dataclass(eq=False, repr=False)
class Rounds:
    """The coordinator's end of every round: bids, the planned motion, the decision."""

    view: SwarmView
    queue: Targets

    def __post_init__(self) -> None:
        self.route: RouteLegs | None = None
        """The route being flown, leg by leg (None: none)."""
        self.plan_s = 0.0
        """How long planning a motion took lately (s, this agent's clock): from the call that
        asked to the one that got the result, the latest, or half the one before if longer."""
        self.plan_token = 0
        """The latest planning job's token (:class:`~.actions.Compute`)."""
        self.braked_transitions = 0
        """Plans this coordinator decided that brake the swarm to rest first (no blend fitted)."""

    def unready(self, now: float) -> list[int]:
        """Members that could not take part in a round now, as their latest state says.

        Missing, stale, out of formation (held, leaving, link lost), without
        autopilot, or not yet flying the latest decision under the current
        topology (``epoch``, ``version``): exactly what would keep a UAV from
        bidding (:meth:`~.participant.Participant.on_round_start`). A round
        opens only without any, and decides only without any: the coordinator
        computes every bid itself, so these states stand in for the bids' word
        that each UAV is there, planning from the same plan.
        """
        fresh = self.view.cfg.timing.neighbor_timeout_s
        r = self.view.committed.r
        return [
            uav
            for uav in self.view.topo.ids
            if uav != self.view.me
            and not (
                (s := self.view.states.get(uav)) is not None
                and s.phase in ("ready", "moving")
                and s.link_ok
                and s.epoch >= r
                and s.version == self.view.version
                and now - self.view.heard.get(uav, -math.inf) <= fresh
            )
        ]

    def _ulmc_bids(
        self, dests: dict[int, Point], now: float, lead_s: float
    ) -> tuple[float, float, set[int]]:
        """Every UAV's ULMC bid (Alg. 3), maximised: ``(t_go, t_move, covered plan targets)``.

        What each UAV would bid: the move time from the farther end of its
        running leg (the distance to its destination is convex along the leg,
        so the ends bound wherever it departs from), the earliest departure
        ``lead_s`` from now (the decision's time to reach everyone, and the
        time to plan it), and the running plan's targets within ``r_cover`` of
        its destination.
        A UAV whose clock runs ahead of ours would have bid a departure that
        much later: its latest state (stamped by its clock, heard by ours)
        says by how much, up to the ``2 · clock_limit_s`` two clocks in
        bounds can differ by (a clock further off refuses decisions anyway).
        No UAV departs before the running plan does (unless that plan first
        brakes to rest: the new one then replaces it from the same stop).
        """
        c, rd = self.view.committed, self.view.round
        assert rd is not None
        skew = [self.view.states[u].t - self.view.heard[u] for u in dests if u in self.view.states]
        ahead = min(max([0.0, *skew]), 2.0 * self.view.cfg.link.clock_limit_s)
        far = max(
            max(math.dist(c.starts[u], d), math.dist(c.dests[u], d)) for u, d in dests.items()
        )
        covered = {
            tid
            for tid, x, y in rd.start.plan_targets
            if any(math.dist((x, y), d) <= self.view.cfg.r_cover for d in dests.values())
        }
        t_go = now + ahead + lead_s
        if c.before is None or c.t_brake <= 0:
            # never before the running plan departs (the motion a blend starts from): with a
            # lead that shrinks as planning speeds up, a bid may fall before the last one
            t_go = max(t_go, c.t_dep)
        return t_go, far / self.view.cfg.v_max, covered

    def decide(self, dests: dict[int, Point], now: float, tries: int = 0) -> list[Action]:
        """Close the round on TP3's destinations, once the motion into them is planned.

        The motion (a blend, braking first, or a route: :class:`.motions.
        MoveJob`) is planned off this call (:class:`~.actions.Compute`) and
        comes back to :meth:`coord_computed` with the clock of its end; its
        departure leaves the time it took to plan the latest motion
        (:attr:`plan_s`, with :data:`PLAN_HEADROOM`) on top of
        ``departure_lead_s``.
        """
        rd = self.view.round
        assert rd is not None
        s = rd.start
        lead = self.view.cfg.timing.departure_lead_s + PLAN_HEADROOM * self.plan_s
        t_go, t_move, covered = self._ulmc_bids(dests, now, lead)
        if s.kind == "midway":
            lost = [tid for tid, _, _ in s.plan_targets if tid not in covered]
            if lost:
                return self.decide_deferred(now, f"target {lost[0]} would no longer be covered")
        self.plan_token += 1
        rd.planning = Pending(self.plan_token, dict(dests), now, tries + 1, self.view.committed.r)
        job = MoveJob(
            self.view.cfg,
            self.view.topo,
            replace(self.view.committed),
            dict(dests),
            t_go,
            t_move,
            now,
            blend=self.view.cfg.blend,
            route=s.kind != "midway",
        )
        return [Compute(self.plan_token, job)]

    def coord_computed(self, token: int, result: object, now: float) -> list[Action]:
        """A planned motion back, at a fresh ``now``: decide it if still relevant and timely.

        Ignored (logged) unless it answers the open round's latest job. The
        round is abandoned if the swarm changed meanwhile (another plan
        committed, a UAV out of formation, no longer coordinator). A motion
        whose departure is no longer as far ahead as a bid made now would be
        (its participants would find their starts behind them) is planned
        again with the lead grown by the time it took, up to
        :data:`PLAN_TRIES` jobs; then the swarm brakes into the plan instead
        (cheap, planned here), never flies a late blend.
        """
        rd = self.view.round
        job = rd.planning if rd is not None else None
        if rd is None or job is None or job.token != token:
            return [Log("warning", f"planning result {token} ignored: no round asks for it")]
        rd.planning = None
        self.plan_s = max(now - job.asked, 0.5 * self.plan_s)
        if not isinstance(result, Move):
            what = f"{type(result).__name__}: {result}"
            return [Log("error", f"planning failed: {what}"), *self.abort(now, "planning failed")]
        if not self.view.is_coordinator:
            self.view.round = None
            return [Log("warning", f"round {rd.start.r} dropped: no longer the coordinator")]
        if self.view.committed.r != job.after or self.view.st.motion not in (
            Motion.READY,
            Motion.MOVING,
        ):
            return self.abort(now, "the swarm changed while its motion was planned", counts=False)
        unready = self.unready(now)
        if unready:
            return self.abort(now, f"UAV(s) {unready} not in formation, or not heard")
        t_go, t_move, _ = self._ulmc_bids(job.dests, now, self.view.cfg.timing.departure_lead_s)
        if result.t_go >= t_go - 1e-9:
            return self._apply_move(result, now)
        late = f"round {rd.start.r}: planning took {now - job.asked:.2f} s"
        if job.tries < PLAN_TRIES:
            return [Log("info", f"{late}; planned again"), *self.decide(job.dests, now, job.tries)]
        brake = MoveJob(
            self.view.cfg,
            self.view.topo,
            replace(self.view.committed),
            dict(job.dests),
            t_go,
            t_move,
            now,
            blend=False,
            route=False,
        )
        return [Log("warning", f"{late}; braking instead"), *self._apply_move(brake(), now)]

    def _apply_move(self, move: Move, now: float) -> list[Action]:
        """Close the round on a planned motion: the common profile (Alg. 3), or Alg. 4's wait."""
        rd = self.view.round
        assert rd is not None
        s = rd.start
        c = self.view.committed
        if move.failed and move.blocked is None:
            return self.decide_deferred(now, f"no transition into the new plan: {move.failed}")
        if move.blocked is not None:
            if s.kind == "midway" or move.running:
                why = f"{move.blocked}; it waits for the swarm to stop"
                return self.decide_deferred(now, why)
            if move.failed:
                why = f"no clear path around the obstacles: {move.failed}"
                return self.decide_given_up(now, why)
            if not move.legs:
                return self.abort(now, "no time left to plan a route around the obstacles")
            return self._decide_route(move.starts, move.legs, move.t_dep, now, move.blocked)
        plan_targets = dict(xy(s.plan_targets)) if s.kind == "midway" else {}
        plan_targets[s.target_id] = (s.tx, s.ty)
        d = build(
            self.view,
            s.r,
            "committed",
            s.target_id,
            move=(move.starts, move.dests, move.t_dep, move.t_move),
            t_brake=move.t_brake,
            plan_targets=plan_targets,
            waiting=[w for w in c.waiting if w[0] != s.target_id],
            blend=move.blend,
        )
        out = self.queue.close(d, now)
        if move.why and any(isinstance(a, Publish) and a.msg is d for a in out):
            self.braked_transitions += 1
            text = f"round {s.r}: the swarm brakes to rest first: {move.why}"
            out += self.view.event(now, "braked_transition", text, "warning")
        return out

    def _decide_route(
        self,
        starts: dict[int, Point],
        legs: tuple[dict[int, Point], ...],
        t_dep: float,
        now: float,
        why: str,
    ) -> list[Action]:
        """From rest, TP3's straight legs are not clear: fly the route's first leg."""
        rd = self.view.round
        assert rd is not None
        d, rt = first_leg(self.view, rd.start, starts, legs, t_dep, why)
        out = self.queue.close(d, now)
        if not any(isinstance(a, Publish) and a.msg is d for a in out):
            return out
        self.route = rt
        text = f"target {d.target_id}: a route of {rt.n} legs around the obstacles ({why})"
        return [*out, *self.view.event(now, "routed", text)]

    def _switch(
        self, dests: dict[int, Point], t_go: float, now: float
    ) -> tuple[dict[int, Point], float, float, float, Blend | None, str]:
        """How the running plan becomes the one to ``dests`` from ``t_go`` (:func:`.switch`)."""
        return switch(self.view, dests, t_go, now)

    def decide_deferred(self, now: float, reason: str, aborted: bool = False) -> list[Action]:
        """Close the round; its target waits for the swarm to stop (Alg. 4) or for a change."""
        rd = self.view.round
        assert rd is not None
        s = rd.start
        waiting = list(self.view.committed.waiting)
        if all(w[0] != s.target_id for w in waiting):
            waiting.append((s.target_id, s.tx, s.ty))  # a retried waiting target keeps its place
        d = build(
            self.view,
            s.r,
            "aborted" if aborted else "deferred",
            s.target_id,
            waiting=waiting,
            reason=reason,
        )
        st = TargetStatus(
            target_id=s.target_id, status="waiting", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [*self.queue.close(d, now), Publish(st)]

    def decide_given_up(self, now: float, reason: str, aborted: bool = False) -> list[Action]:
        rd = self.view.round
        assert rd is not None
        s = rd.start
        outcome: Outcome = "aborted" if aborted else "given_up"
        d = build(
            self.view,
            s.r,
            outcome,
            s.target_id,
            waiting=[w for w in self.view.committed.waiting if w[0] != s.target_id],
            reason=reason,
        )
        self.view.final[s.target_id] = "given_up"
        st = TargetStatus(
            target_id=s.target_id, status="given_up", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [
            *self.queue.close(d, now),
            Publish(st),
            *self.view.event(now, outcome, f"target {s.target_id}: {reason}", "warning"),
        ]

    def abort(self, now: float, reason: str, *, counts: bool = True) -> list[Action]:
        """Close the open round with nothing applied; its target waits (and is tried again).

        A round that failed by itself (``counts``: a missing bid, TP3 too slow)
        counts against its target, which is given up after :data:`MAX_ATTEMPTS`.
        """
        rd = self.view.round
        assert rd is not None
        t = self.view.targets.get(rd.start.target_id)
        if t is not None and counts:
            t.attempts += 1
        if t is not None and t.attempts >= MAX_ATTEMPTS:
            why = f"plan abandoned {t.attempts} times, last: {reason}"
            return self.decide_given_up(now, why, aborted=True)
        return self.decide_deferred(now, f"plan abandoned: {reason}", aborted=True)

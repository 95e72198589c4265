"""The coordinator's part: targets in, rounds opened, bids computed, decisions out.

The coordinator — the lowest live member id — accepts targets
(:mod:`.targets`) and opens one round at a time when the swarm is ready.
It computes every UAV's bid itself, from what the round's messages carry
(issue 16; ``docs/interpretations.md``, "Bids without a round trip"): the
KMA bids from the round's base (so ``round`` names the root), the ULMC bids
from the destinations in the root's ``tp3_done``; the one phase it waits in
is TP3 (:class:`~agent.protocol.states.RoundPhase`). It closes the round with a
decision built by :func:`agent.protocol.decisions.build`. A hold closes an
open round with its target requeued (``aborted``, the target ``waiting``);
a target is given up only when TP3 fails for it, after :data:`MAX_ATTEMPTS`
rounds that failed by themselves, when no clear path around the obstacles
reaches it, or when the swarm ends — never because of a hold.

No motion is decided whose legs or blend enter an obstacle (:mod:`.motions`).
"""

from __future__ import annotations

import math
from dataclasses import replace

from agent.errors import RemoteProtocolError
from agent.messages import (
    Decision,
    RoundStart,
    TargetStatus,
    Tp3Done,
)
from agent.protocol.actions import Action, Compute, Hold, Log, Publish
from agent.protocol.decisions import Outcome, build
from agent.protocol.motions import Move, MoveJob, RouteLegs, first_leg, next_leg, switch
from agent.protocol.states import HoldCause, Input, Membership, Motion, RoundPhase
from agent.protocol.targets import Targets
from agent.protocol.view import Pending, Round, Target, pack, xy
from planner import Point, anchors, coverage, elect_root
from planner.blend import Blend

__all__ = ["MAX_ATTEMPTS", "PLAN_HEADROOM", "PLAN_TRIES", "Coordinator"]


MAX_ATTEMPTS = 5
"""A target whose rounds failed by themselves this often (not by a hold) is given up."""

PLAN_TRIES = 3
"""Jobs a round asks for its motion before it brakes into the plan instead (planned inline)."""

PLAN_HEADROOM = 1.5
"""A departure leaves this many times the latest planning time ahead (:attr:`Coordinator.plan_s`):
room for the next job to run as long, and some."""


class Coordinator(Targets):
    """The coordinator's part of every round, and the holds that cut rounds short."""

    route: RouteLegs | None = None
    """The route being flown, leg by leg (None: none)."""

    plan_s: float = 0.0
    """How long planning a motion took lately (s, this agent's clock): from the call that
    asked to the one that got the result, the latest, or half the one before if longer."""

    plan_token: int = 0
    """The latest planning job's token (:class:`~.actions.Compute`)."""

    # -- holds --------------------------------------------------------------------------

    def hold(self, now: float, reason: str, cause: HoldCause = HoldCause.FAULT) -> list[Action]:
        """Brake this UAV; a coordinator closes its open round with the target requeued."""
        if not self.member or not self.st.can(Input.HOLD):
            return []
        already = self.st.motion is Motion.HOLD
        self.st.apply(Input.HOLD, cause)
        self.fault_at = now
        if already:
            return []
        if now < self.t_switch:
            # A change's move cut short: its new edges may not hold where we stop, so they do
            # not come into force; the coordinator completes the move once everyone is at rest.
            self.interrupted = True
        out: list[Action] = [Hold(reason), *self.event(now, "hold", reason, "warning")]
        if self.round is not None and self.is_coordinator:
            out += self.abort(now, reason, counts=False)  # a hold never gives a target up
        return out

    # -- rounds ---------------------------------------------------------------------------

    def ready(self, now: float) -> bool:
        """True if a round may open: everyone heard, in formation, not held, no change running."""
        if self.st.motion not in (Motion.READY, Motion.MOVING) or self.gone:
            return False
        if self.st.membership is not Membership.MEMBER:
            return False
        if now < self.t_switch or self.interrupted:
            return False
        if any(u not in self.alive for u in self.topo.ids):
            return False
        return not self.unready(now)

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
        fresh = self.cfg.timing.neighbor_timeout_s
        r = self.committed.r
        return [
            uav
            for uav in self.topo.ids
            if uav != self.me
            and not (
                (s := self.states.get(uav)) is not None
                and s.phase in ("ready", "moving")
                and s.link_ok
                and s.epoch >= r
                and s.version == self.version
                and now - self.heard.get(uav, -math.inf) <= fresh
            )
        ]

    def coordinate(self, now: float) -> list[Action]:
        """Open the next round if the swarm is ready and none is open.

        Topology changes come first, each decided with the swarm at rest:
        recovery from a lost or leaving UAV, the move after a reconfiguration's
        switch, a requested reconfiguration, then arrivals; targets after them.
        """
        if not self.is_coordinator or self.round is not None or now < self.decide_after:
            return []
        if self.gone:
            if not self.quorum():
                return []  # cut off from most of the swarm: hold, decide nothing (a partition)
            if self.interrupted:
                return self.coord_complete(now)
            return self.coord_recover(now)
        if not self.ready(now):
            return []
        c = self.committed
        if self.route is not None and self.route.r != c.r:
            self.route = None  # something else was decided (a resume, a change): plan again
        if not c.running(now) and (self.after_switch or self.reconfig or self.join_requests):
            if self.after_switch is not None:
                return self.coord_move(now)
            if self.reconfig is not None:
                return self.coord_reconfigure(now)
            return self.coord_join(now)
        if self.route is not None:  # new targets wait for the route's last leg
            return [] if c.running(now) else self.coord_route(now)
        if self.fold_backlog:
            tid, kind = self.fold_backlog.pop(0), "midway"
        elif c.waiting and not c.running(now):
            tid, kind = c.waiting[0][0], "start"
            self.fold_backlog = [w[0] for w in c.waiting[1:]]
        elif self.pending:
            tid = self.pending.pop(0)
            kind = "midway" if c.running(now) and c.plan_targets else "start"
        else:
            return []
        t = self.targets.get(tid)
        if t is None:
            # a waiting entry this agent never saw accepted: its own coordinates, checked
            w = next((w for w in c.waiting if w[0] == tid), None)
            if w is None or self.target_problem(tid, (w[1], w[2])) is not None:
                c.waiting = [v for v in c.waiting if v[0] != tid]
                return self.event(now, "target_dropped", f"target {tid} is unknown", "warning")
            seq = max([0] + [v.seq for v in self.targets.values()]) + 1
            t = self.targets[tid] = Target(tid, w[1], w[2], seq)
        if tid in self.final:
            c.waiting = [v for v in c.waiting if v[0] != tid]
            return []
        existing = {k: (v.x, v.y) for k, v in self.targets.items() if v.seq < t.seq}
        plan_targets = {} if kind == "start" else c.plan_targets
        # KMA (§4.2): every UAV's bid is a function of the round's base, the earlier targets,
        # the target and Ẽ, all of which the round carries; planner.elect_root evaluates
        # them all, bit-identical to each UAV's kma_bid, and takes the smallest.
        base = {u: c.dests[u] for u in self.topo.ids}
        cov = coverage(base, existing, self.cfg.r_s)
        root = elect_root(
            self.topo, base, anchors(cov), (t.x, t.y), r_s=self.cfg.r_s, r_c=self.cfg.r_c
        )
        start = RoundStart(
            r=self.new_round(),
            after=c.r,
            kind="midway" if kind == "midway" else "start",
            target_id=tid,
            tx=t.x,
            ty=t.y,
            base=pack(c.dests),
            existing=pack(existing),
            plan_targets=pack(plan_targets),
            version=self.version,
            root=root,
        )
        self.round = Round(start, now, phase_since=now, root=root, repeat=start)
        return [Publish(start)]

    def coord_tp3(self, m: Tp3Done, now: float) -> list[Action]:
        """The root's TP3 result: the ULMC bids and the motion to plan, or the round fails."""
        rd = self.round
        if rd is None or rd.start.r != m.r or rd.phase is not RoundPhase.TP3 or m.root != rd.root:
            return []
        if rd.planning is not None:
            return []  # the root repeats its result until the decision: planned already
        if not m.ok:
            if rd.start.kind == "midway":
                return self._decide_deferred(now, f"TP3 failed: {m.reason}")
            return self._decide_given_up(now, f"TP3 failed: {m.reason}")
        dests = xy(m.dests)
        if set(dests) != set(self.topo.ids) or len(dests) != len(m.dests):
            raise RemoteProtocolError(f"round {m.r}: TP3's result does not list every UAV once")
        unready = self.unready(now)
        if unready:
            return self.abort(now, f"UAV(s) {unready} not in formation, or not heard")
        return self._decide(dests, now)

    def _ulmc_bids(
        self, dests: dict[int, Point], now: float, lead_s: float
    ) -> tuple[float, float, set[int]]:
        """Every UAV's ULMC bid (Alg. 3), maximised: ``(t_go, t_move, covered plan targets)``.

        What each UAV would bid: the move time from the farther end of its
        running leg (the distance to its destination is convex along the leg,
        so the ends bound wherever it departs from), the earliest departure
        ``lead_s`` from now (the decision's time to reach everyone, and the
        time to plan it), and the running plan's targets within ``r_s`` of
        its destination.
        A UAV whose clock runs ahead of ours would have bid a departure that
        much later: its latest state (stamped by its clock, heard by ours)
        says by how much, up to the ``2 · clock_limit_s`` two clocks in
        bounds can differ by (a clock further off refuses decisions anyway).
        """
        c, rd = self.committed, self.round
        assert rd is not None
        skew = [self.states[u].t - self.heard[u] for u in dests if u in self.states]
        ahead = min(max([0.0, *skew]), 2.0 * self.cfg.link.clock_limit_s)
        far = max(
            max(math.dist(c.starts[u], d), math.dist(c.dests[u], d)) for u, d in dests.items()
        )
        covered = {
            tid
            for tid, x, y in rd.start.plan_targets
            if any(math.dist((x, y), d) <= self.cfg.r_s for d in dests.values())
        }
        return now + ahead + lead_s, far / self.cfg.v_max, covered

    def _decide(self, dests: dict[int, Point], now: float, tries: int = 0) -> list[Action]:
        """Close the round on TP3's destinations, once the motion into them is planned.

        The motion (a blend, braking first, or a route: :class:`.motions.
        MoveJob`) is planned off this call (:class:`~.actions.Compute`) and
        comes back to :meth:`coord_computed` with the clock of its end; its
        departure leaves the time it took to plan the latest motion
        (:attr:`plan_s`, with :data:`PLAN_HEADROOM`) on top of
        ``departure_lead_s``.
        """
        rd = self.round
        assert rd is not None
        s = rd.start
        lead = self.cfg.timing.departure_lead_s + PLAN_HEADROOM * self.plan_s
        t_go, t_move, covered = self._ulmc_bids(dests, now, lead)
        if s.kind == "midway":
            lost = [tid for tid, _, _ in s.plan_targets if tid not in covered]
            if lost:
                return self._decide_deferred(now, f"target {lost[0]} would no longer be covered")
        self.plan_token += 1
        rd.planning = Pending(self.plan_token, dict(dests), now, tries + 1, self.committed.r)
        job = MoveJob(
            self.cfg,
            self.topo,
            replace(self.committed),
            dict(dests),
            t_go,
            t_move,
            blend=self.cfg.blend,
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
        rd = self.round
        job = rd.planning if rd is not None else None
        if rd is None or job is None or job.token != token:
            return [Log("warning", f"planning result {token} ignored: no round asks for it")]
        rd.planning = None
        self.plan_s = max(now - job.asked, 0.5 * self.plan_s)
        if not isinstance(result, Move):
            what = f"{type(result).__name__}: {result}"
            return [Log("error", f"planning failed: {what}"), *self.abort(now, "planning failed")]
        if not self.is_coordinator:
            self.round = None
            return [Log("warning", f"round {rd.start.r} dropped: no longer the coordinator")]
        if self.committed.r != job.after or self.st.motion not in (Motion.READY, Motion.MOVING):
            return self.abort(now, "the swarm changed while its motion was planned", counts=False)
        unready = self.unready(now)
        if unready:
            return self.abort(now, f"UAV(s) {unready} not in formation, or not heard")
        t_go, _, _ = self._ulmc_bids(job.dests, now, self.cfg.timing.departure_lead_s)
        if result.t_go >= t_go - 1e-9:
            return self._apply_move(result, now)
        late = f"round {rd.start.r}: planning took {now - job.asked:.2f} s"
        if job.tries < PLAN_TRIES:
            return [Log("info", f"{late}; planned again"), *self._decide(job.dests, now, job.tries)]
        brake = MoveJob(
            self.cfg,
            self.topo,
            replace(self.committed),
            dict(job.dests),
            t_go,
            result.t_move,
            blend=False,
            route=False,
        )
        return [Log("warning", f"{late}; braking instead"), *self._apply_move(brake(), now)]

    def _apply_move(self, move: Move, now: float) -> list[Action]:
        """Close the round on a planned motion: the common profile (Alg. 3), or Alg. 4's wait."""
        rd = self.round
        assert rd is not None
        s = rd.start
        c = self.committed
        if move.failed and move.blocked is None:
            return self._decide_deferred(now, f"no transition into the new plan: {move.failed}")
        if move.blocked is not None:
            if s.kind == "midway" or move.running:
                why = f"{move.blocked}; it waits for the swarm to stop"
                return self._decide_deferred(now, why)
            if move.failed:
                why = f"no clear path around the obstacles: {move.failed}"
                return self._decide_given_up(now, why)
            if not move.legs:
                return self.abort(now, "no time left to plan a route around the obstacles")
            return self._decide_route(move.starts, move.legs, move.t_dep, now, move.blocked)
        plan_targets = dict(xy(s.plan_targets)) if s.kind == "midway" else {}
        plan_targets[s.target_id] = (s.tx, s.ty)
        d = build(
            self,
            s.r,
            "committed",
            s.target_id,
            move=(move.starts, move.dests, move.t_dep, move.t_move),
            t_brake=move.t_brake,
            plan_targets=plan_targets,
            waiting=[w for w in c.waiting if w[0] != s.target_id],
            blend=move.blend,
        )
        out = self.close(d, now)
        if move.why and any(isinstance(a, Publish) and a.msg is d for a in out):
            self.braked_transitions += 1
            text = f"round {s.r}: the swarm brakes to rest first: {move.why}"
            out += self.event(now, "braked_transition", text, "warning")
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
        rd = self.round
        assert rd is not None
        d, rt = first_leg(self, rd.start, starts, legs, t_dep, why)
        out = self.close(d, now)
        if not any(isinstance(a, Publish) and a.msg is d for a in out):
            return out
        self.route = rt
        text = f"target {d.target_id}: a route of {rt.n} legs around the obstacles ({why})"
        return [*out, *self.event(now, "routed", text)]

    def coord_route(self, now: float) -> list[Action]:
        """The route's leg has ended: decide the next one from rest (the last with the target)."""
        rt, self.route = self.route, None
        assert rt is not None
        nxt = next_leg(self, rt, now)
        if nxt is None:
            return []
        d, self.route = nxt
        out = self.close(d, now)
        if not any(isinstance(a, Publish) and a.msg is d for a in out):
            self.route = None
        return out

    def _switch(
        self, dests: dict[int, Point], t_go: float
    ) -> tuple[dict[int, Point], float, float, float, Blend | None, str]:
        """How the running plan becomes the one to ``dests`` from ``t_go`` (:func:`.switch`)."""
        return switch(self, dests, t_go)

    def _decide_deferred(self, now: float, reason: str, aborted: bool = False) -> list[Action]:
        """Close the round; its target waits for the swarm to stop (Alg. 4) or for a change."""
        rd = self.round
        assert rd is not None
        s = rd.start
        waiting = list(self.committed.waiting)
        if all(w[0] != s.target_id for w in waiting):
            waiting.append((s.target_id, s.tx, s.ty))  # a retried waiting target keeps its place
        d = build(
            self,
            s.r,
            "aborted" if aborted else "deferred",
            s.target_id,
            waiting=waiting,
            reason=reason,
        )
        st = TargetStatus(
            target_id=s.target_id, status="waiting", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [*self.close(d, now), Publish(st)]

    def _decide_given_up(self, now: float, reason: str, aborted: bool = False) -> list[Action]:
        rd = self.round
        assert rd is not None
        s = rd.start
        outcome: Outcome = "aborted" if aborted else "given_up"
        d = build(
            self,
            s.r,
            outcome,
            s.target_id,
            waiting=[w for w in self.committed.waiting if w[0] != s.target_id],
            reason=reason,
        )
        self.final[s.target_id] = "given_up"
        st = TargetStatus(
            target_id=s.target_id, status="given_up", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [
            *self.close(d, now),
            Publish(st),
            *self.event(now, outcome, f"target {s.target_id}: {reason}", "warning"),
        ]

    def abort(self, now: float, reason: str, *, counts: bool = True) -> list[Action]:
        """Close the open round with nothing applied; its target waits (and is tried again).

        A round that failed by itself (``counts``: a missing bid, TP3 too slow)
        counts against its target, which is given up after :data:`MAX_ATTEMPTS`.
        """
        rd = self.round
        assert rd is not None
        t = self.targets.get(rd.start.target_id)
        if t is not None and counts:
            t.attempts += 1
        if t is not None and t.attempts >= MAX_ATTEMPTS:
            why = f"plan abandoned {t.attempts} times, last: {reason}"
            return self._decide_given_up(now, why, aborted=True)
        return self._decide_deferred(now, f"plan abandoned: {reason}", aborted=True)

    def coord_tick(self, now: float) -> list[Action]:
        """The coordinator's timeouts and repeats, then the next round if due."""
        out: list[Action] = []
        rd = self.round
        tm = self.cfg.timing
        if rd is not None:
            blind = [
                u
                for u, st in self.states.items()
                if not st.link_ok and u in self.topo and u not in self.gone
            ]
            if blind or not self.link_ok:
                return self.abort(now, f"UAV(s) {blind or [self.me]} lost their autopilot")
            unready = self.unready(now)
            if unready:  # as a missing bid did: the round cannot end well
                return self.abort(now, f"UAV(s) {unready} not in formation, or not heard")
            if rd.planning is not None:
                if now - rd.planning.asked > tm.tp3_timeout_s:
                    why = f"planning its motion did not finish within {tm.tp3_timeout_s:g} s"
                    return self.abort(now, why)
            elif rd.phase is RoundPhase.TP3 and now - rd.phase_since > tm.tp3_timeout_s:
                return self.abort(now, f"TP3 did not finish within {tm.tp3_timeout_s:g} s")
            if rd.repeat is not None and now - self._last_retransmit >= tm.retransmit_s:
                out.append(Publish(rd.repeat))
        if self._last_decision is not None:
            # The swarm's state, for anyone who missed it: often at first, then now and then.
            gap = tm.retransmit_s if now - self._decided_at < 3.0 else 2.0
            if now - self._decision_sent_at >= gap:
                self._decision_sent_at = now
                out.append(Publish(self._last_decision))
        out += self._report_covered(now)
        return out + self.coordinate(now)

    def remember_decision(self, m: Decision, now: float) -> None:
        """The coordinator repeats its latest decision for anyone who missed it."""
        self._last_decision = m
        self._decided_at = now

    def _report_covered(self, now: float) -> list[Action]:
        """Plan targets whose covering UAV has arrived: tell the ground station."""
        c = self.committed
        if c.running(now) or not c.plan_targets:
            return []
        out: list[Action] = []
        tol = self.cfg.timing.arrival_tolerance_m
        for tid, tp in c.plan_targets.items():
            if tid in self.covered_reported:
                continue
            u = min(self.topo.ids, key=lambda v: (math.dist(tp, c.dests[v]), v))
            here = (
                self.position
                if u == self.me
                else ((self.states[u].x, self.states[u].y) if u in self.states else None)
            )
            if here is None or math.dist(here, c.dests[u]) > tol:
                continue
            self.covered_reported.add(tid)
            self.final[tid] = "covered"
            st = TargetStatus(
                target_id=tid,
                status="covered",
                t=now,
                x=tp[0],
                y=tp[1],
                by=u,
                reason=f"{math.dist(here, tp):.1f} m from UAV {u}",
            )
            out.append(Publish(st))
        return out

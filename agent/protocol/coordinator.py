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

from agent.errors import RemoteProtocolError
from agent.messages import (
    Decision,
    RoundStart,
    TargetStatus,
    Tp3Done,
)
from agent.protocol.actions import Action, Hold, Publish
from agent.protocol.decisions import Outcome, build, legs_problem
from agent.protocol.motions import RouteLegs, first_leg, next_leg, switch
from agent.protocol.states import HoldCause, Input, Membership, Motion, RoundPhase
from agent.protocol.targets import Targets
from agent.protocol.view import Round, Target, pack, xy
from planner import PlannerError, Point, anchors, coverage, elect_root
from planner.blend import Blend

__all__ = ["MAX_ATTEMPTS", "Coordinator"]


MAX_ATTEMPTS = 5
"""A target whose rounds failed by themselves this often (not by a hold) is given up."""


class Coordinator(Targets):
    """The coordinator's part of every round, and the holds that cut rounds short."""

    route: RouteLegs | None = None
    """The route being flown, leg by leg (None: none)."""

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
        """The root's TP3 result: the ULMC bids and the decision, or the round fails."""
        rd = self.round
        if rd is None or rd.start.r != m.r or rd.phase is not RoundPhase.TP3 or m.root != rd.root:
            return []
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

    def _ulmc_bids(self, dests: dict[int, Point], now: float) -> tuple[float, float, set[int]]:
        """Every UAV's ULMC bid (Alg. 3), maximised: ``(t_go, t_move, covered plan targets)``.

        What each UAV would bid: the move time from the farther end of its
        running leg (the distance to its destination is convex along the leg,
        so the ends bound wherever it departs from), the earliest departure
        ``departure_lead_s`` from now (the decision's time to reach everyone),
        and the running plan's targets within ``r_s`` of its destination.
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
        return now + ahead + self.cfg.timing.departure_lead_s, far / self.cfg.v_max, covered

    def _decide(self, dests: dict[int, Point], now: float) -> list[Action]:
        """Close the round on TP3's destinations: the common profile (Alg. 3), or Alg. 4's wait."""
        rd = self.round
        assert rd is not None
        s = rd.start
        t_go, t_move, covered = self._ulmc_bids(dests, now)
        if s.kind == "midway":
            lost = [tid for tid, _, _ in s.plan_targets if tid not in covered]
            if lost:
                return self._decide_deferred(now, f"target {lost[0]} would no longer be covered")
        c = self.committed
        t_brake = 0.0
        blend: Blend | None = None
        why = ""
        if c.running(t_go) and c.before is not None and t_go < c.t_dep:
            # Still braking into a plan that has not departed: this one replaces it, from the
            # same stop (the braking goes on: t_brake at that plan's departure).
            t_brake = t_dep = c.t_dep
            starts = dict(c.starts)
        elif c.running(t_go) and not self.cfg.blend:
            # Stop the running plan (together, on its common profile), then start this one.
            t_brake = max(t_go, c.t_dep)
            stop = c.braked(t_brake)
            t_dep = stop.profile.t_end
            starts = {u: stop.position(u, t_dep) for u in self.topo.ids}
            why = "blending is off (swarm.blend)"
        elif c.running(t_go):
            # Blend the running motion into this plan (planner.blend.transition, as `tpmp plan`
            # does); brake to rest first only where no blend keeps the limits.
            try:
                starts, t_dep, t_move, t_brake, blend, why = self._switch(dests, t_go)
            except PlannerError as e:  # (TP3 named every member: not expected)
                return self._decide_deferred(now, f"no transition into the new plan: {e}")
        else:
            t_dep = t_go
            starts = {u: c.position(u, t_dep) for u in self.topo.ids}
        blocked = legs_problem(self.cfg, starts, dests)
        if blocked is not None:
            if s.kind == "midway" or c.running(t_go):
                return self._decide_deferred(now, f"{blocked}; it waits for the swarm to stop")
            return self._decide_route(starts, dests, t_dep, now, blocked)
        plan_targets = dict(xy(s.plan_targets)) if s.kind == "midway" else {}
        plan_targets[s.target_id] = (s.tx, s.ty)
        d = build(
            self,
            s.r,
            "committed",
            s.target_id,
            move=(starts, dests, t_dep, t_move),
            t_brake=t_brake,
            plan_targets=plan_targets,
            waiting=[w for w in c.waiting if w[0] != s.target_id],
            blend=blend,
        )
        out = self.close(d, now)
        if why and any(isinstance(a, Publish) and a.msg is d for a in out):
            self.braked_transitions += 1
            text = f"round {s.r}: the swarm brakes to rest first: {why}"
            out += self.event(now, "braked_transition", text, "warning")
        return out

    def _decide_route(
        self, starts: dict[int, Point], dests: dict[int, Point], t_dep: float, now: float, why: str
    ) -> list[Action]:
        """From rest, TP3's straight legs are not clear: fly a route's first leg, or give up."""
        rd = self.round
        assert rd is not None
        try:
            d, rt = first_leg(self, rd.start, starts, dests, t_dep, why)
        except PlannerError as e:
            return self._decide_given_up(now, f"no clear path around the obstacles: {e}")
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
            if rd.phase is RoundPhase.TP3 and now - rd.phase_since > tm.tp3_timeout_s:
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

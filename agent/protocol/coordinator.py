"""The coordinator's part: targets in, rounds opened, bids computed, decisions out.

The coordinator — the lowest live member id — accepts targets
(:mod:`.targets`) and opens one round at a time when the swarm is ready.
It computes every UAV's bid itself, from what the round's messages carry
(issue 16; ``docs/interpretations.md``, "Bids without a round trip"): the
KMA bids from the round's base (so ``round`` names the root), the ULMC bids
from the destinations in the root's ``tp3_done``; the one phase it waits in
is TP3 (:class:`~agent.protocol.states.RoundPhase`). It closes the round with a
decision built by :func:`agent.protocol.decisions.build`, once the motion
into it is planned (:mod:`.rounds`). A hold closes an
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
from agent.protocol.motions import next_leg
from agent.protocol.records import Round, Target, pack, xy
from agent.protocol.rounds import MAX_ATTEMPTS, PLAN_HEADROOM, PLAN_TRIES, Rounds
from agent.protocol.states import HoldCause, Input, Membership, Motion, RoundPhase
from planner import anchors, coverage, elect_root

__all__ = ["MAX_ATTEMPTS", "PLAN_HEADROOM", "PLAN_TRIES", "Coordinator"]


class Coordinator(Rounds):
    """The coordinator's part of every round, and the holds that cut rounds short."""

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

    def coordinate(self, now: float) -> list[Action]:
        """Open the next round if the swarm is ready and none is open.

        Topology changes come first, each decided with the swarm at rest:
        recovery from a lost or leaving UAV (only with a majority backing us,
        :meth:`~.backing.Backing.backed`), the move after a reconfiguration's
        switch, a requested reconfiguration, then arrivals; targets after them.
        """
        self.back(now)
        if not self.is_coordinator or self.round is not None or now < self.decide_after:
            return []
        if self.gone:
            if not self.backed(now):
                # Without a majority of Ẽ backing us, hold and decide nothing: cut off from
                # most of the swarm (a partition), or its members back another coordinator.
                return []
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
            tid = self.next_pending()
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
        # the targets before it (§4.2), and any covered already: fair planning
        # (next_pending) may have covered a later one first, and it must stay covered
        existing = {
            k: (v.x, v.y)
            for k, v in self.targets.items()
            if k != tid and (v.seq < t.seq or self.final.get(k) == "covered")
        }
        plan_targets = {} if kind == "start" else c.plan_targets
        # KMA (§4.2): every UAV's bid is a function of the round's base, the earlier targets,
        # the target and Ẽ, all of which the round carries; planner.elect_root evaluates
        # them all, bit-identical to each UAV's kma_bid, and takes the smallest.
        base = {u: c.dests[u] for u in self.topo.ids}
        cov = coverage(base, existing, self.cfg.r_cover)
        root = elect_root(
            self.topo, base, anchors(cov), (t.x, t.y), r_s=self.cfg.r_cover, r_c=self.cfg.r_c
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
        """Plan targets whose covering UAV has arrived: tell the ground station.

        Also those of a plan that ended before the committed one departs (it was
        decided in the plan's last seconds, departing from rest: the phase did end).
        """
        c = self.committed
        if c.before is not None and now < c.t_dep and not c.before.running(now):
            c = c.before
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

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
from dataclasses import dataclass

from agent.errors import RemoteProtocolError
from agent.messages import (
    Decision,
    RoundStart,
    TargetStatus,
    Tp3Done,
)
from agent.protocol.actions import Action, Hold, Publish
from agent.protocol.backing import Backing
from agent.protocol.motions import next_leg
from agent.protocol.records import Round, Target, pack, xy
from agent.protocol.rounds import MAX_ATTEMPTS, PLAN_HEADROOM, PLAN_TRIES, Rounds
from agent.protocol.states import HoldCause, Input, Membership, Motion, RoundPhase
from agent.protocol.targets import Targets
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from planner import anchors, coverage, elect_root

__all__ = ["MAX_ATTEMPTS", "PLAN_HEADROOM", "PLAN_TRIES", "Coordinator"]


@dataclass(eq=False, repr=False)
class Coordinator:
    """The coordinator's part of every round, and the holds that cut rounds short."""

    view: SwarmView
    backing: Backing
    queue: Targets
    changes: TopologyChanges
    rounds: Rounds

    def __post_init__(self) -> None:
        self.fold_backlog: list[int] = []
        self._last_decision: Decision | None = None
        self._decided_at = 0.0
        self._decision_sent_at = 0.0

    # -- holds --------------------------------------------------------------------------

    def hold(self, now: float, reason: str, cause: HoldCause = HoldCause.FAULT) -> list[Action]:
        """Brake this UAV; a coordinator closes its open round with the target requeued."""
        if not self.view.member or not self.view.st.can(Input.HOLD):
            return []
        already = self.view.st.motion is Motion.HOLD
        self.view.st.apply(Input.HOLD, cause)
        self.view.fault_at = now
        if already:
            return []
        if now < self.view.t_switch:
            # A change's move cut short: its new edges may not hold where we stop, so they do
            # not come into force; the coordinator completes the move once everyone is at rest.
            self.view.interrupted = True
        out: list[Action] = [Hold(reason), *self.view.event(now, "hold", reason, "warning")]
        if self.view.round is not None and self.view.is_coordinator:
            out += self.rounds.abort(now, reason, counts=False)  # a hold never gives a target up
        return out

    # -- rounds ---------------------------------------------------------------------------

    def ready(self, now: float) -> bool:
        """True if a round may open: everyone heard, in formation, not held, no change running."""
        if self.view.st.motion not in (Motion.READY, Motion.MOVING) or self.view.gone:
            return False
        if self.view.st.membership is not Membership.MEMBER:
            return False
        if now < self.view.t_switch or self.view.interrupted:
            return False
        if any(u not in self.view.alive for u in self.view.topo.ids):
            return False
        return not self.rounds.unready(now)

    def coordinate(self, now: float) -> list[Action]:
        """Open the next round if the swarm is ready and none is open.

        Topology changes come first, each decided with the swarm at rest:
        recovery from a lost or leaving UAV (only with a majority backing us,
        :meth:`~.backing.Backing.backed`), the move after a reconfiguration's
        switch, a requested reconfiguration, then arrivals; targets after them.
        """
        self.backing.back(now)
        if (
            not self.view.is_coordinator
            or self.view.round is not None
            or now < self.queue.decide_after
        ):
            return []
        if self.view.gone:
            if not self.backing.backed(now):
                # Without a majority of Ẽ backing us, hold and decide nothing: cut off from
                # most of the swarm (a partition), or its members back another coordinator.
                return []
            if self.view.interrupted:
                return self.changes.coord_complete(now)
            return self.changes.coord_recover(now)
        if not self.ready(now):
            return []
        c = self.view.committed
        if self.rounds.route is not None and self.rounds.route.r != c.r:
            self.rounds.route = None  # something else was decided (a resume, a change): plan again
        if not c.running(now) and (
            self.changes.after_switch or self.changes.reconfig or self.view.join_requests
        ):
            if self.changes.after_switch is not None:
                return self.changes.coord_move(now)
            if self.changes.reconfig is not None:
                return self.changes.coord_reconfigure(now)
            return self.changes.coord_join(now)
        if self.rounds.route is not None:  # new targets wait for the route's last leg
            return [] if c.running(now) else self.coord_route(now)
        if self.fold_backlog:
            tid, kind = self.fold_backlog.pop(0), "midway"
        elif c.waiting and not c.running(now):
            tid, kind = c.waiting[0][0], "start"
            self.fold_backlog = [w[0] for w in c.waiting[1:]]
        elif self.view.pending:
            tid = self.queue.next_pending()
            kind = "midway" if c.running(now) and c.plan_targets else "start"
        else:
            return []
        t = self.view.targets.get(tid)
        if t is None:
            # a waiting entry this agent never saw accepted: its own coordinates, checked
            w = next((w for w in c.waiting if w[0] == tid), None)
            if w is None or self.view.target_problem(tid, (w[1], w[2])) is not None:
                c.waiting = [v for v in c.waiting if v[0] != tid]
                return self.view.event(now, "target_dropped", f"target {tid} is unknown", "warning")
            seq = max([0] + [v.seq for v in self.view.targets.values()]) + 1
            t = self.view.targets[tid] = Target(tid, w[1], w[2], seq)
        if tid in self.view.final:
            c.waiting = [v for v in c.waiting if v[0] != tid]
            return []
        # the targets before it (§4.2), and any covered already: fair planning
        # (next_pending) may have covered a later one first, and it must stay covered
        existing = {
            k: (v.x, v.y)
            for k, v in self.view.targets.items()
            if k != tid and (v.seq < t.seq or self.view.final.get(k) == "covered")
        }
        plan_targets = {} if kind == "start" else c.plan_targets
        # KMA (§4.2): every UAV's bid is a function of the round's base, the earlier targets,
        # the target and Ẽ, all of which the round carries; planner.elect_root evaluates
        # them all, bit-identical to each UAV's kma_bid, and takes the smallest.
        base = {u: c.dests[u] for u in self.view.topo.ids}
        cov = coverage(base, existing, self.view.cfg.r_cover)
        root = elect_root(
            self.view.topo,
            base,
            anchors(cov),
            (t.x, t.y),
            r_s=self.view.cfg.r_cover,
            r_c=self.view.cfg.r_c,
        )
        start = RoundStart(
            r=self.view.new_round(),
            after=c.r,
            kind="midway" if kind == "midway" else "start",
            target_id=tid,
            tx=t.x,
            ty=t.y,
            base=pack(c.dests),
            existing=pack(existing),
            plan_targets=pack(plan_targets),
            version=self.view.version,
            root=root,
        )
        self.view.round = Round(start, now, phase_since=now, root=root, repeat=start)
        return [Publish(start)]

    def coord_tp3(self, m: Tp3Done, now: float) -> list[Action]:
        """The root's TP3 result: the ULMC bids and the motion to plan, or the round fails."""
        rd = self.view.round
        if rd is None or rd.start.r != m.r or rd.phase is not RoundPhase.TP3 or m.root != rd.root:
            return []
        if rd.planning is not None:
            return []  # the root repeats its result until the decision: planned already
        if not m.ok:
            if rd.start.kind == "midway":
                return self.rounds.decide_deferred(now, f"TP3 failed: {m.reason}")
            return self.rounds.decide_given_up(now, f"TP3 failed: {m.reason}")
        dests = xy(m.dests)
        if set(dests) != set(self.view.topo.ids) or len(dests) != len(m.dests):
            raise RemoteProtocolError(f"round {m.r}: TP3's result does not list every UAV once")
        unready = self.rounds.unready(now)
        if unready:
            return self.rounds.abort(now, f"UAV(s) {unready} not in formation, or not heard")
        return self.rounds.decide(dests, now)

    def coord_route(self, now: float) -> list[Action]:
        """The route's leg has ended: decide the next one from rest (the last with the target)."""
        rt, self.rounds.route = self.rounds.route, None
        assert rt is not None
        nxt = next_leg(self.changes, rt, now)
        if nxt is None:
            return []
        d, self.rounds.route = nxt
        out = self.queue.close(d, now)
        if not any(isinstance(a, Publish) and a.msg is d for a in out):
            self.rounds.route = None
        return out

    def coord_tick(self, now: float) -> list[Action]:
        """The coordinator's timeouts and repeats, then the next round if due."""
        out: list[Action] = []
        rd = self.view.round
        tm = self.view.cfg.timing
        if rd is not None:
            blind = [
                u
                for u, st in self.view.states.items()
                if not st.link_ok and u in self.view.topo and u not in self.view.gone
            ]
            if blind or not self.view.link_ok:
                return self.rounds.abort(
                    now, f"UAV(s) {blind or [self.view.me]} lost their autopilot"
                )
            unready = self.rounds.unready(now)
            if unready:  # as a missing bid did: the round cannot end well
                return self.rounds.abort(now, f"UAV(s) {unready} not in formation, or not heard")
            if rd.planning is not None:
                if now - rd.planning.asked > tm.tp3_timeout_s:
                    why = f"planning its motion did not finish within {tm.tp3_timeout_s:g} s"
                    return self.rounds.abort(now, why)
            elif rd.phase is RoundPhase.TP3 and now - rd.phase_since > tm.tp3_timeout_s:
                return self.rounds.abort(now, f"TP3 did not finish within {tm.tp3_timeout_s:g} s")
            if rd.repeat is not None and now - self.view.last_retransmit >= tm.retransmit_s:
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
        c = self.view.committed
        if c.before is not None and now < c.t_dep and not c.before.running(now):
            c = c.before
        if c.running(now) or not c.plan_targets:
            return []
        out: list[Action] = []
        tol = self.view.cfg.timing.arrival_tolerance_m
        for tid, tp in c.plan_targets.items():
            if tid in self.view.covered_reported:
                continue
            u = min(self.view.topo.ids, key=lambda v: (math.dist(tp, c.dests[v]), v))
            here = (
                self.view.position
                if u == self.view.me
                else (
                    (self.view.states[u].x, self.view.states[u].y)
                    if u in self.view.states
                    else None
                )
            )
            if here is None or math.dist(here, c.dests[u]) > tol:
                continue
            self.view.covered_reported.add(tid)
            self.view.final[tid] = "covered"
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

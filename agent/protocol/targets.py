"""Targets: the coordinator's bounded queue, and every agent's record of each target's life.

A submission is checked (finite, lat/lon in range, in the operating area, no
clash with an id in use) and queued within bounds — at most :data:`MAX_OPEN`
open targets, :data:`MAX_PER_SOURCE` from one sender — or refused with the
reason; queued targets are planned fairly (:meth:`Targets.next_pending`).
The sender is the ground station the submission's key names (authenticated
by Zenoh's access control), never the ``source`` the message carries: that
is the submitter's own label, and a flooder varying it would otherwise fill
the queue past every per-sender limit. Other agents learn targets from the
coordinator's ``accepted`` statuses, which pass the same checks. When the
swarm ends, every open target is given up (:meth:`Targets.give_up_all`), so
none is left without a final status.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.errors import RemoteProtocolError
from agent.geo import to_local
from agent.messages import Decision, SubmitReply, TargetStatus, TargetSubmit
from agent.protocol.actions import Action, Log, Publish
from agent.protocol.checks import problem
from agent.protocol.records import Target
from agent.protocol.view import SwarmView
from planner import Point

__all__ = ["FINAL", "MAX_ATTEMPTS", "MAX_OPEN", "MAX_PER_SOURCE", "Targets"]

MAX_OPEN = 256
"""At most this many accepted targets may wait for coverage at once; more are refused."""

MAX_PER_SOURCE = 64
"""At most this many of them may come from one sender (a ground station's key name)."""

MAX_ATTEMPTS = 5
"""A target whose rounds failed by themselves this often (not by a hold) is given up: an
abandoned plan (:meth:`agent.protocol.rounds.Rounds.abort`) or a decision withheld."""

FINAL = ("covered", "given_up", "refused")
"""Target statuses that end a target's life."""


@dataclass(eq=False, repr=False)
class Targets:
    """Accepting, learning and ending targets, and closing rounds with their decisions."""

    view: SwarmView

    def __post_init__(self) -> None:
        self.seq = 0
        self.next_target_id = 1_000_000 + 1_000 * self.view.me
        self.decide_after = -math.inf  # our own last decision failed our check: wait until then

    def open_targets(self, sender: str | None = None) -> int:
        """Accepted targets without a final status (submitted by ``sender``, if given)."""
        return sum(
            1
            for t in self.view.targets.values()
            if t.id not in self.view.final and (sender is None or t.sender == sender)
        )

    def next_pending(self) -> int:
        """Take the next target to plan: the oldest queued one of the sender with the fewest
        open targets, so a flood from one ground station delays nobody else's target."""
        load: dict[str, int] = {}
        for t in self.view.targets.values():
            if t.id not in self.view.final:
                load[t.sender] = load.get(t.sender, 0) + 1

        def sender(tid: int) -> str:
            t = self.view.targets.get(tid)
            return t.sender if t is not None else ""

        best = min(
            range(len(self.view.pending)), key=lambda i: load.get(sender(self.view.pending[i]), 0)
        )
        return self.view.pending.pop(best)

    def submit(
        self, sub: TargetSubmit, now: float, sender: str
    ) -> tuple[SubmitReply, list[Action]]:
        """A target submission from ``sender`` (the key's ground station, ``gcs/<name>``),
        at the coordinator's queryable; answers accepted or refused."""
        if not self.view.is_coordinator:
            return SubmitReply(
                accepted=False, reason=f"not the coordinator (UAV {self.view.coordinator} is)"
            ), []
        if sub.x is not None and sub.y is not None:
            p = (float(sub.x), float(sub.y))
        elif (
            sub.lat is not None
            and sub.lon is not None
            and abs(sub.lat) <= 90
            and abs(sub.lon) <= 180
        ):
            p = to_local(self.view.cfg.origin, sub.lat, sub.lon)
        else:
            return self._refuse(now, sub.target_id, (math.nan, math.nan), "lat/lon out of range")
        tid = sub.target_id
        if tid is not None and tid in self.view.targets:
            t = self.view.targets[tid]
            if math.dist((t.x, t.y), p) <= 1e-6:
                return SubmitReply(accepted=True, target_id=tid, seq=t.seq, reason="duplicate"), []
        why = self.view.target_problem(tid, p)
        if why is None and self.open_targets() >= MAX_OPEN:
            why = f"the queue is full ({MAX_OPEN} targets open)"
        if why is None and self.open_targets(sender) >= MAX_PER_SOURCE:
            why = f"{sender} has {MAX_PER_SOURCE} targets open already"
        if why is not None:
            return self._refuse(now, tid, p, why)
        if tid is None:
            while self.next_target_id in self.view.targets:
                self.next_target_id += 1
            tid = self.next_target_id
        self.seq = max([self.seq] + [t.seq for t in self.view.targets.values()]) + 1
        self.view.targets[tid] = Target(tid, p[0], p[1], self.seq, sub.source, sender)
        self.view.pending.append(tid)
        status = TargetStatus(target_id=tid, status="accepted", t=now, x=p[0], y=p[1])
        out: list[Action] = [
            Publish(status),
            Log("info", f"target {tid} accepted as #{self.seq}"),
        ]
        reply = SubmitReply(accepted=True, target_id=tid, seq=self.seq)
        return reply, out

    def _refuse(
        self, now: float, tid: int | None, p: Point, reason: str
    ) -> tuple[SubmitReply, list[Action]]:
        # a refusal never echoes a number it could not encode
        x, y = (p[0], p[1]) if math.isfinite(p[0]) and math.isfinite(p[1]) else (0.0, 0.0)
        st = TargetStatus(target_id=tid, status="refused", t=now, x=x, y=y, reason=reason)
        out = [Publish(st), *self.view.event(now, "target_refused", reason, "warning")]
        return SubmitReply(accepted=False, target_id=tid, reason=reason), out

    def on_target_status(self, msg: TargetStatus, now: float) -> list[Action]:
        """The coordinator's word on a target: learn it (if it passes a submission's checks)."""
        tid = msg.target_id
        if tid is None:
            return []
        if msg.status in FINAL:
            self.view.final.setdefault(tid, msg.status)
            if msg.status == "covered":
                self.view.covered_reported.add(tid)
            if tid in self.view.pending:
                self.view.pending.remove(tid)
            return []
        if msg.status != "accepted" or tid in self.view.targets:
            return []
        why = self.view.target_problem(tid, (msg.x, msg.y))
        if why is None and self.open_targets() >= MAX_OPEN:
            why = "the queue is full"
        if why is not None:
            raise RemoteProtocolError(f"accepted target {tid} refused: {why}")
        seq = max([0] + [t.seq for t in self.view.targets.values()]) + 1
        self.view.targets[tid] = Target(tid, msg.x, msg.y, seq)
        self.view.pending.append(tid)
        return []

    def close(self, d: Decision, now: float) -> list[Action]:
        """Close the open round with ``d``; if our own check withholds it, its target is
        planned again (it had left the queue for the round), or given up once its rounds
        failed :data:`MAX_ATTEMPTS` times."""
        out = self._check(d, now)
        t = self.view.targets.get(d.target_id)
        if any(isinstance(a, Publish) and a.msg is d for a in out) or t is None:
            return out
        if t.id in self.view.final or any(w[0] == t.id for w in self.view.committed.waiting):
            return out  # ended already, or still waiting in the plan in force: retried from there
        t.attempts += 1
        if t.attempts < MAX_ATTEMPTS:
            if t.id not in self.view.pending:
                self.view.pending.insert(0, t.id)  # first again once the coordinator decides again
            return out
        self.view.final[t.id] = "given_up"
        why = f"decision withheld {t.attempts} times by our own check (decision_withheld events)"
        st = TargetStatus(target_id=t.id, status="given_up", t=now, x=t.x, y=t.y, reason=why)
        return [
            *out,
            Publish(st),
            *self.view.event(now, "given_up", f"target {t.id}: {why}", "warning"),
        ]

    def _check(self, d: Decision, now: float) -> list[Action]:
        """Close the open round with ``d`` if it passes our own check before flying."""
        self.view.round = None
        why = problem(self.view, d, now)
        if why is None:
            return [Publish(d)]
        self.decide_after = now + 5.0
        return self.view.event(now, "decision_withheld", f"decision {d.r} not sent: {why}", "error")

    def give_up_all(self, now: float, reason: str) -> list[Action]:
        """The swarm ends: every accepted target without a final status gets one."""
        out: list[Action] = []
        for t in sorted(self.view.targets.values(), key=lambda t: t.seq):
            if t.id in self.view.final:
                continue
            self.view.final[t.id] = "given_up"
            st = TargetStatus(target_id=t.id, status="given_up", t=now, x=t.x, y=t.y, reason=reason)
            out.append(Publish(st))
        self.view.pending.clear()
        return out

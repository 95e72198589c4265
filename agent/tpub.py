"""One UAV's side of distributed TP3: the TPUB frame, driven by help requests and replies.

Theory of operation
-------------------
Centralised TP3 (:func:`planner.tp3`) keeps a stack of frames, one per UAV
that is working on a request. Distributed, each UAV holds at most its own
frame: requests flow away from the root (a UAV never asks the one that asked
it), so a UAV is only ever asked by one neighbour at a time, which waits.
What a UAV needs to step is local: its destination, its covered targets, its
neighbours' destinations (the asker's comes with the request, a helper's with
its reply, the rest are the round's base) and its target point (carried in the
request). The decisions are :func:`planner.tpub_step`'s, in the same order,
so the destinations equal the centralised ones exactly.

The "nothing changed below" rule of centralised TP3 travels as the reply's
``progressed`` flag: a frame has progressed if it moved, dropped a target, or
got a progressed reply from a helper.

Each reply also carries the destinations of its sender and of every UAV
below it that has taken part so far (``HelpReply.dests``); the root's
``Tp3Done`` lists them over the base, so that the coordinator learns every
destination with TP3's result and computes the ULMC bids itself (issue 16).

This class is sans-IO: methods return the messages to send.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from agent.messages import HelpReply, HelpRequest, Tp3Done
from planner import AskHelp, DropTarget, Move, Point, Topology, tpub_step
from planner.tp3 import Obstacle, default_max_steps

__all__ = ["TpubRunner"]


@dataclass(slots=True)
class _Frame:
    aim: Point
    parent: int | None  # None: this UAV is the root
    req: int  # the request being served (0 for the root)
    changed: bool = False
    waiting: int | None = None  # id of our own request to a helper, if any
    helper: int | None = None


class TpubRunner:
    """TP3 as one UAV runs it in round ``r``.

    Parameters
    ----------
    r : int
        Round number.
    me : int
        This UAV's id.
    topology : Topology
    base : mapping of int to Point
        Every UAV's destination at the start of the round.
    covered : mapping of int to Point
        The existing targets this UAV covers at its base destination.
    tau : Point
        The round's target.
    r_plan, r_s : float
        Planning communication range (``r_c - margin``) and sensing range.
    obstacles : sequence of Obstacle
        Circles destinations stay out of (the swarm's ``[swarm] obstacles``), as
        :func:`planner.tp3` is given them.
    """

    def __init__(
        self,
        r: int,
        me: int,
        topology: Topology,
        base: Mapping[int, Point],
        covered: Mapping[int, Point],
        tau: Point,
        *,
        r_plan: float,
        r_s: float,
        obstacles: Sequence[Obstacle] = (),
    ) -> None:
        self.r = r
        self.me = me
        self.neighbors = topology.neighbors(me)
        self.dest: Point = base[me]
        self.known: dict[int, Point] = {v: base[v] for v in self.neighbors}
        self.base = dict(base)
        self.below: dict[int, Point] = {}
        """Destinations of the UAVs below this one, as their replies brought them up."""
        self.covered = dict(covered)
        self.dropped: list[int] = []
        self.tau = tau
        self.r_plan = r_plan
        self.r_s = r_s
        self.obstacles = tuple(obstacles)
        self.steps = 0
        self.cap = default_max_steps(len(topology))
        self.frame: _Frame | None = None
        self._next_req = 1
        self._replies: dict[tuple[int, int], HelpReply] = {}
        self.done: Tp3Done | None = None

    # -- entry points --------------------------------------------------------------

    def start_root(self) -> list[HelpRequest | HelpReply | Tp3Done]:
        """This UAV was elected root: start TP3."""
        if self.frame is not None or self.done is not None:
            return []
        self.frame = _Frame(self.tau, None, 0)
        return self._run()

    def on_request(self, m: HelpRequest) -> list[HelpRequest | HelpReply | Tp3Done]:
        """A neighbour asks for help; duplicates get the same answer again."""
        cached = self._replies.get((m.src, m.req))
        if cached is not None:
            return [cached]
        if self.frame is not None:
            return []  # already serving it (a retransmission), or a protocol fault
        self.known[m.src] = (m.src_x, m.src_y)
        self.frame = _Frame((m.aim_x, m.aim_y), m.src, m.req)
        return self._run()

    def on_reply(self, m: HelpReply) -> list[HelpRequest | HelpReply | Tp3Done]:
        """A helper answered our request."""
        f = self.frame
        if f is None or f.waiting != m.req or f.helper != m.src:
            return []  # stale or duplicate
        self.known[m.src] = (m.x, m.y)
        self.below.update({u: (x, y) for u, x, y in m.dests if u != self.me})
        self.below[m.src] = (m.x, m.y)
        f.waiting = f.helper = None
        if not m.progressed:
            # The helper changed nothing: asking again would change nothing (planner.tp3).
            if f.parent is None:
                return self._finish(False, "no UAV below the root could make progress")
            return [self._reply(f, f.changed)]
        f.changed = True
        return self._run()

    def pending_request(self) -> HelpRequest | None:
        """Our unanswered request, for retransmission."""
        f = self.frame
        if f is None or f.waiting is None or f.helper is None:
            return None
        return self._request(f, f.helper, f.waiting)

    # -- the frame loop --------------------------------------------------------------

    def _run(self) -> list[HelpRequest | HelpReply | Tp3Done]:
        f = self.frame
        assert f is not None
        while True:
            if f.parent is None and math.dist(self.tau, self.dest) <= self.r_s:
                return self._finish(True, "")
            self.steps += 1
            if self.steps > self.cap:
                if f.parent is None:
                    return self._finish(False, f"step cap {self.cap} reached")
                return [self._reply(f, f.changed)]
            step = tpub_step(
                self.dest,
                f.aim,
                self.known,
                self.covered,
                r_c=self.r_plan,
                r_s=self.r_s,
                obstacles=self.obstacles,
                parent=f.parent,
            )
            if isinstance(step, Move):
                self.dest = step.destination
                if f.parent is not None:
                    return [self._reply(f, True)]
                continue
            if isinstance(step, DropTarget):
                del self.covered[step.target]
                self.dropped.append(step.target)
                f.changed = True
                continue
            if isinstance(step, AskHelp):
                f.waiting, f.helper = self._next_req, step.uav
                self._next_req += 1
                return [self._request(f, step.uav, f.waiting)]
            if f.parent is None:
                return self._finish(False, f"UAV {self.me}: {step.reason}")
            return [self._reply(f, f.changed)]

    def _request(self, f: _Frame, helper: int, req: int) -> HelpRequest:
        aim = self.tau if f.parent is None else self.known[f.parent]
        return HelpRequest(
            r=self.r,
            req=req,
            src=self.me,
            dst=helper,
            aim_x=aim[0],
            aim_y=aim[1],
            src_x=self.dest[0],
            src_y=self.dest[1],
        )

    def _reply(self, f: _Frame, progressed: bool) -> HelpReply:
        assert f.parent is not None
        reply = HelpReply(
            r=self.r,
            req=f.req,
            src=self.me,
            dst=f.parent,
            x=self.dest[0],
            y=self.dest[1],
            progressed=progressed,
            dests=_triples({**self.below, self.me: self.dest}),
        )
        self._replies[(f.parent, f.req)] = reply
        self.frame = None
        return reply

    def _finish(self, ok: bool, reason: str) -> list[HelpRequest | HelpReply | Tp3Done]:
        self.frame = None
        dests = _triples({**self.base, **self.below, self.me: self.dest}) if ok else []
        self.done = Tp3Done(
            r=self.r, root=self.me, ok=ok, steps=self.steps, reason=reason, dests=dests
        )
        return [self.done]


def _triples(d: Mapping[int, Point]) -> list[tuple[int, float, float]]:
    """Positions as sorted ``[id, x, y]`` triples, as the messages carry them."""
    return [(u, p[0], p[1]) for u, p in sorted(d.items())]

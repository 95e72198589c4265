"""The swarm as one agent sees it: the state the protocol's parts share, and questions on it.

:class:`SwarmView` holds what several parts read or change (the committed plan, the targets,
the members heard, the topology in force, the agent's two enums) and the read-only questions
on it (who coordinates, which edges are watched, where a point may lie). The parts are
composed over it (:mod:`.core`); :meth:`.core.SwarmProtocol.snapshot` freezes it, with the
parts' own state, for tests and status views.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterator
from typing import Literal

from agent.config import SwarmConfig
from agent.errors import RemoteProtocolError
from agent.messages import XY, Event, Leaving, Routes, State
from agent.protocol.actions import Action, Leg, Log, Publish
from agent.protocol.records import Committed, Part, Round, Target
from agent.protocol.states import AgentState, Membership, Phase
from planner import Point, Topology
from planner.ulmc import Profile

__all__ = ["SLACK_M", "Level", "SwarmView"]

Level = Literal["info", "warning", "error"]
"""An event's level."""

SLACK_M = 1000.0
"""A reported position may lie this far outside the operating area's bounds, no farther."""


CLOCK_SAY_S = 10.0
"""A refusal for a wrong clock is repeated at most this often (seconds)."""


class SwarmView:
    """The shared state of one agent's protocol and the read-only questions on it."""

    def __init__(self, config: SwarmConfig, me: int, *, now: float, join: bool) -> None:
        self.cfg = config
        self.topo: Topology = config.topology
        self.configured = frozenset(self.topo.ids)
        """The configured members of Ẽ (built once: the config's topology is built per call)."""
        self.known = frozenset(u.id for u in config.uavs)
        if me not in self.known:
            raise ValueError(f"UAV {me} is not in the swarm")
        if me not in self.topo and not join:
            raise ValueError(f"UAV {me} is a reserve: start it with --join")
        self.me = me
        self.st = AgentState(Membership.JOINING if join else Membership.MEMBER)
        self.version = 0
        self.prev_topo = self.topo  # in force until t_switch
        self.t_switch = -math.inf
        self.interrupted = False  # a hold cut the change's move short: no switch yet
        self.gone: dict[int, Point] = {}  # members lost or leaving, and their last positions
        self.lost: dict[int, bool] = {}  # of those, lost by their token only: is it back?
        self.leave_reason: str | None = None
        # heard (and when, on our clock), not yet confirmed by the leaver
        self.leave_claims: dict[int, tuple[Leaving, float]] = {}
        self.join_requests: dict[int, Point] = {}
        self.join_aim: Point | None = None
        """Where this joining UAV flies to ask to join (None: not aiming; set when admitted)."""
        self.alive: set[int] = {me}
        self.states: dict[int, State] = {}
        self.heard: dict[int, float] = {}  # when each peer's state last arrived (our clock)
        still = Profile(0.0, 0.0, config.v_max, config.a_max)
        f = {u: p for u, p in config.formation.items() if u in self.topo}
        self.committed = Committed(0, f, dict(f), 0.0, 0.0, still)
        self.targets: dict[int, Target] = {}
        self.pending: list[int] = []  # accepted targets without a round yet
        self.covered_reported: set[int] = set()
        self.final: dict[int, str] = {}  # targets with a final status: covered, given_up, refused
        self.round: Round | None = None  # when coordinator
        self.part: Part | None = None
        home = config.formation[me]
        self.leg = Leg(home, home, still)
        self.last_retransmit = now
        """When repeats were last due (the tick's retransmission timer, shared by every part)."""
        self.next_round = 1
        _ = self.topo.hop_matrix  # computed now, not in the middle of the first round
        self.position: Point = home
        self.velocity: Point = (0.0, 0.0)
        self.link_ok = True
        self.r_plan = config.r_c - config.margin_m
        self.r_settled = min(
            self.r_plan + config.timing.arrival_tolerance_m, config.r_c - config.guard_m
        )
        """Longest edge a fault hold resumes from by itself: a plan's r_c - margin plus the
        slack of an arrival (autopilots stop within ``arrival_tolerance_m`` of their
        destination), never past the safety monitor's r_c - guard_m."""
        self.created = now
        self.fault_at = -math.inf  # the latest fault that holds us (alarm, silence, refusal)
        self.formed_at: float | None = None  # when the UAV first stood in formation
        self.clock_off: str | None = None  # why our clock is too far off the autopilot's GPS time
        self.clock_said = -math.inf  # when the clock_off event was last sent (at most every 10 s)
        self.own_states: collections.deque[float] = collections.deque(maxlen=64)
        lo_x = min(p[0] for p in config.area) - SLACK_M
        hi_x = max(p[0] for p in config.area) + SLACK_M
        lo_y = min(p[1] for p in config.area) - SLACK_M
        hi_y = max(p[1] for p in config.area) + SLACK_M
        self._bounds = (lo_x, hi_x, lo_y, hi_y)

    # -- the state, as the rest of the code asks for it -------------------------------

    @property
    def member(self) -> bool:
        """True while this UAV is part of Ẽ (leaving included, until the recovery)."""
        return self.st.in_swarm

    @property
    def joining(self) -> bool:
        """True while this UAV is outside Ẽ and asking to join."""
        return self.st.membership is Membership.JOINING

    @property
    def held(self) -> bool:
        """True while no committed leg is flown (hold, link lost, landing)."""
        return self.st.held

    @property
    def phase(self) -> Phase:
        """The phase this agent reports."""
        return self.st.phase

    # -- who is who ---------------------------------------------------------------------

    @property
    def coordinator(self) -> int:
        """The coordinator: the lowest live id among the members (-1 if none is heard)."""
        return next(self._live_members(), -1)

    def _live_members(self) -> Iterator[int]:
        """Members of Ẽ whose token we hear, not gone, lowest id first (a generator: the
        coordinator is its first); us only as a member (a joiner must not coordinate)."""
        alive, gone, me, member = self.alive, self.gone, self.me, self.member
        return (u for u in self.topo.ids if u in alive and u not in gone and (member or u != me))

    def quorum(self) -> bool:
        """True while the members we hear (us included) outnumber those lost by their tokens alone.

        A lost token may be a partition; a partition's minority must not
        decide the others failed: its decisions would fly it alone and split
        the swarm's topology versions. A member that announced its leave is
        out for sure and counts on neither side.
        """
        return sum(1 for _ in self._live_members()) > sum(1 for u in self.lost if u in self.topo)

    @property
    def is_coordinator(self) -> bool:
        """True if this agent coordinates the rounds."""
        return self.member and self.coordinator == self.me

    def topology_at(self, now: float) -> Topology:
        """The topology in force: the previous one until a change's switch (if its move ends)."""
        return self.topo if now >= self.t_switch and not self.interrupted else self.prev_topo

    def guarded_neighbors(self, now: float) -> tuple[int, ...]:
        """The neighbours whose edges the safety monitor must watch now.

        Before a change's switch, the old edges among the remaining UAVs (the
        move keeps them); after it, the new ones. Lost or leaving UAVs are out.
        """
        topo = self.topology_at(now)
        if not self.member or self.me not in topo:
            return ()
        return tuple(v for v in topo.neighbors(self.me) if v in self.topo and v not in self.gone)

    def full_rate_peers(self, now: float) -> frozenset[int] | None:
        """Whose state this agent hears at the full rate; None: everyone's (the coordinator).

        Its Ẽ-neighbours, in the topology decided and, until a change's switch,
        the one flown (a change's new neighbours are heard before their edges
        are watched): the safety monitor's and the silence timer's peers. The
        coordinator decides from the whole swarm's current state. Everyone
        else is heard in the summaries (``docs/protocol.md``, "State traffic").
        """
        if self.is_coordinator:
            return None
        out: set[int] = set()
        for topo in (self.topo, self.topology_at(now)):
            if self.me in topo:
                out.update(topo.neighbors(self.me))
        return frozenset(out)

    def stale_after_s(self, uav: int, now: float) -> float:
        """How long ``uav``'s latest state counts as current here.

        ``neighbor_timeout_s`` for a full-rate peer; a peer heard only in the
        summaries gets one summary period more, so that the regular gap
        between its summaries never looks like a silence.
        """
        tm = self.cfg.timing
        peers = self.full_rate_peers(now)
        if peers is None or uav in peers:
            return tm.neighbor_timeout_s
        return tm.neighbor_timeout_s + tm.summary_period_s

    def routes(self, now: float) -> Routes:
        """This UAV's static routing table over the topology in force."""
        topo = self.topology_at(now)
        table = sorted(topo.routing_table(self.me).items()) if self.me in topo else []
        return Routes(uav=self.me, table=table, version=self.version)

    def plausible(self, x: float, y: float) -> bool:
        """True if ``(x, y)`` is finite and within the area's bounds plus :data:`SLACK_M`."""
        lo_x, hi_x, lo_y, hi_y = self._bounds
        return math.isfinite(x) and math.isfinite(y) and lo_x <= x <= hi_x and lo_y <= y <= hi_y

    def check_known(self, uav: int, what: str) -> None:
        """:class:`RemoteProtocolError` if ``uav``, named by ``what``, is not in the swarm."""
        if uav not in self.known:
            raise RemoteProtocolError(f"{what} names unknown UAV {uav}")

    def target_problem(self, tid: int | None, p: Point) -> str | None:
        """Why a target at ``p`` cannot be accepted (a submission's checks), or None."""
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return "the position is not a finite number"
        if not self.cfg.in_area(p):
            return f"({p[0]:.1f}, {p[1]:.1f}) lies outside the operating area"
        if tid is not None and tid in self.targets:
            t = self.targets[tid]
            if math.dist((t.x, t.y), p) > 1e-6:
                return f"target id {tid} is already used elsewhere"
        return None

    def target_points(self) -> dict[int, Point]:
        """Every known target's position."""
        return {t.id: (t.x, t.y) for t in self.targets.values()}

    # -- helpers every part uses ----------------------------------------------------------

    def event(self, now: float, code: str, text: str, level: Level = "info") -> list[Action]:
        """An event for the ground station and a log line."""
        return [
            Publish(Event(t=now, code=code, text=text, uav=self.me, level=level)),
            Log("warning" if level != "info" else "info", f"{code}: {text}"),
        ]

    def clock_refusal(self, now: float, what: str) -> list[Action]:
        """``what`` is refused while our clock is off: an event, at most every CLOCK_SAY_S."""
        if self.clock_off is None or now - self.clock_said < CLOCK_SAY_S:
            return []
        self.clock_said = now
        return self.event(now, "clock_off", f"UAV {self.me}: {what}: {self.clock_off}", "error")

    def new_round(self) -> int:
        """The next round number: after every round seen and every decision applied."""
        r = max(self.next_round, self.committed.r + 1)
        self.next_round = r + 1
        return r

    def requeued(self) -> list[XY]:
        """The waiting targets and the running plan's uncovered ones: planned again later."""
        c = self.committed
        extra = [(t, *p) for t, p in c.plan_targets.items() if t not in self.covered_reported]
        return list(c.waiting) + [w for w in extra if all(w[0] != v[0] for v in c.waiting)]

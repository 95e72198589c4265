"""The swarm protocol of one agent, sans-IO: messages and time in, messages and flight out.

Theory of operation
-------------------
Targets are planned one *round* at a time, in an order every UAV agrees on.
The *coordinator* — the lowest id among the live agents, so no election is
needed — accepts targets (``submit``), gives each a sequence number and opens
rounds; it never plans for anyone. A round for target τ runs:

1. ``RoundStart`` (coordinator): τ, the kind (``start`` when the swarm stands
   still, ``midway`` when a plan is running: Alg. 4), the base destinations,
   the earlier targets and the running plan's targets. It is self-contained,
   so every UAV plans from the same state even after lost traffic.
2. ``KmaBid`` (every UAV): its own count of disturbed anchors (§4.2). The
   coordinator announces the smallest bid's UAV as root (``RootElected``).
3. TP3 as ``HelpRequest``/``HelpReply`` between Ẽ-neighbours
   (:mod:`agent.tpub`); the root ends it with ``Tp3Done``.
4. ``UlmcBid`` (every UAV): its new destination, its minimum move time and
   earliest departure, and which of the plan's targets it would cover.
5. ``Decision`` (coordinator): ``committed`` with the maxima of the bids
   (Alg. 3) — or, for a midway target that would uncover a plan target,
   ``deferred`` (it waits for the swarm to stop); ``given_up`` when TP3 fails;
   ``aborted`` on a timeout or a lost UAV. Nothing is applied before the
   decision, and a decision carries the whole resulting state, so a plan
   that cannot complete leaves nothing half-done: everyone keeps flying the
   last committed plan, which ends standing still.

Every UAV flies its committed leg on the common profile
(:class:`planner.ulmc.Profile`): the same fraction ``s(t)`` of its path at
every instant, which keeps Ẽ feasible (Theorem 4).

Lost messages: open bids and unanswered requests are sent again every
``retransmit_s``; the coordinator repeats its latest round message; duplicates
are recognised by round and request numbers and answered idempotently.

The protocol takes ``now`` (swarm clock) in every call and returns
:data:`Action` values; it has no sockets, threads, clocks or logging.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum

from agent.config import SwarmConfig
from agent.errors import RemoteProtocolError
from agent.geo import to_local
from agent.messages import (
    XY,
    Alarm,
    Command,
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    JoinRequest,
    KmaBid,
    Leaving,
    Message,
    Reconfigure,
    RootElected,
    RoundStart,
    Routes,
    State,
    SubmitReply,
    TargetStatus,
    TargetSubmit,
    Tp3Done,
    UlmcBid,
)
from agent.tpub import TpubRunner
from planner import (
    PlannerError,
    Point,
    Topology,
    TopologyError,
    coverage,
    join,
    kma_bid,
    reconfigure,
    recover,
)
from planner.kma import anchors
from planner.ulmc import Braked, Profile

__all__ = [
    "Action",
    "Depart",
    "Fly",
    "Hold",
    "Leg",
    "Log",
    "Phase",
    "Publish",
    "Send",
    "SwarmProtocol",
]


# -- actions -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Publish:
    """Broadcast ``msg`` on the key of its kind."""

    msg: Message


@dataclass(frozen=True, slots=True)
class Send:
    """Deliver ``msg`` to one UAV's inbox."""

    uav: int
    msg: Message


@dataclass(frozen=True, slots=True)
class Leg:
    """A committed straight leg on the common profile.

    ``before`` is the previous leg, braked to rest, flown until this one
    departs: a plan replaced mid-flight first stops, everyone together, so
    that no autopilot is asked for a jump in velocity.
    """

    start: Point
    dest: Point
    profile: Profile | Braked
    before: Leg | None = None

    def setpoint(self, t: float) -> tuple[Point, Point]:
        """Position and velocity (m, m/s, ENU) the UAV should have at time ``t``."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before.setpoint(t)
        s, rate = self.profile.progress(t)
        dx, dy = self.dest[0] - self.start[0], self.dest[1] - self.start[1]
        return (self.start[0] + s * dx, self.start[1] + s * dy), (rate * dx, rate * dy)

    def braked(self, t: float) -> Leg:
        """This leg stopped from time ``t`` on, along the same line and common profile."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before  # already braking into a leg that has not started
        if isinstance(self.profile, Braked):
            return (
                self
                if self.profile.t_brake <= t
                else Leg(self.start, self.dest, Braked(self.profile.base, t))
            )
        return Leg(self.start, self.dest, Braked(self.profile, t))


@dataclass(frozen=True, slots=True)
class Fly:
    """Fly ``leg`` (replacing the current one)."""

    leg: Leg


@dataclass(frozen=True, slots=True)
class Hold:
    """Brake and hold position now."""

    reason: str


@dataclass(frozen=True, slots=True)
class Depart:
    """This UAV is out of the swarm: return home and land (``fly_home``), then stop the agent."""

    reason: str
    fly_home: bool


@dataclass(frozen=True, slots=True)
class Log:
    """A line for the agent's log."""

    level: str
    text: str


Action = Publish | Send | Fly | Hold | Depart | Log
"""What the protocol asks its adapters to do."""


class Phase(Enum):
    """Where an agent stands in its flight life (set by the flight layer)."""

    STARTING = "starting"
    READY = "ready"  # in formation, taking part in rounds
    HOLD = "hold"  # braked by an alarm or a command; no new rounds
    LANDING = "landing"
    LINK_LOST = "link_lost"
    JOINING = "joining"  # outside Ẽ, flying to a member and asking to join
    LEAVING = "leaving"  # announced its departure, waiting for the swarm to recover
    LEFT = "left"  # out of Ẽ


# -- internal state -----------------------------------------------------------------


@dataclass(slots=True)
class _Committed:
    """The swarm's agreed state after the last decided round."""

    r: int
    dests: dict[int, Point]
    starts: dict[int, Point]
    t_dep: float
    t_move: float
    profile: Profile | Braked
    plan_targets: dict[int, Point] = field(default_factory=dict)
    waiting: list[XY] = field(default_factory=list)
    before: _Committed | None = None
    t_brake: float = 0.0
    """The plan this one replaced, braked to rest, flown until ``t_dep``."""

    def position(self, uav: int, t: float) -> Point:
        """Where ``uav`` is on the committed plan at time ``t``."""
        if self.before is not None and t < self.t_dep:
            return self.before.position(uav, t)
        s, _ = self.profile.progress(t)
        a, b = self.starts[uav], self.dests[uav]
        return (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))

    def braked(self, t_brake: float) -> _Committed:
        """This plan stopped from ``t_brake`` on (its own braking segment is over by then)."""
        base = self.profile.base if isinstance(self.profile, Braked) else self.profile
        return _Committed(
            self.r, self.dests, self.starts, self.t_dep, self.t_move, Braked(base, t_brake)
        )

    def leg(self, uav: int) -> Leg:
        """The leg ``uav`` flies."""
        before = self.before.leg(uav) if self.before is not None else None
        return Leg(self.starts[uav], self.dests[uav], self.profile, before)

    def running(self, t: float) -> bool:
        return t < self.profile.t_end


@dataclass(slots=True)
class _Target:
    id: int
    x: float
    y: float
    seq: int


@dataclass(slots=True)
class _Round:
    """The coordinator's view of an open round."""

    start: RoundStart
    opened: float
    phase: str = "kma"  # kma -> tp3 -> ulmc
    phase_since: float = 0.0
    kma: dict[int, KmaBid] = field(default_factory=dict)
    root: int | None = None
    ulmc: dict[int, UlmcBid] = field(default_factory=dict)
    repeat: Message | None = None


@dataclass(slots=True)
class _Part:
    """This UAV's part in a round."""

    start: RoundStart
    runner: TpubRunner
    kma: KmaBid
    root: int | None = None
    tp3_done: Tp3Done | None = None
    ulmc: UlmcBid | None = None


_LOOPBACK = (RoundStart, KmaBid, RootElected, Tp3Done, UlmcBid, Decision)
"""Messages an agent publishes and must also act on itself."""


def _xy(items: Iterable[XY]) -> dict[int, Point]:
    return {i: (x, y) for i, x, y in items}


def _pack(d: dict[int, Point]) -> list[XY]:
    return [(i, p[0], p[1]) for i, p in sorted(d.items())]


class SwarmProtocol:
    """One agent's protocol state machine.

    Parameters
    ----------
    config : SwarmConfig
    me : int
        This UAV's id.
    now : float
        Swarm clock at creation.
    join : bool
        Start outside Ẽ and ask to join it (a reserve, or a UAV that left).
    """

    def __init__(self, config: SwarmConfig, me: int, *, now: float, join: bool = False) -> None:
        self.cfg = config
        self.topo: Topology = config.topology
        self.known = frozenset(u.id for u in config.uavs)
        if me not in self.known:
            raise ValueError(f"UAV {me} is not in the swarm")
        if me not in self.topo and not join:
            raise ValueError(f"UAV {me} is a reserve: start it with --join")
        self.me = me
        self.member = me in self.topo and not join
        self.joining = join
        self.version = 0
        self.prev_topo = self.topo  # in force until t_switch
        self.t_switch = -math.inf
        self.interrupted = False  # a hold cut the change's move short: no switch yet
        self.gone: dict[int, Point] = {}  # members lost or leaving, and their last positions
        self.leave_reason: str | None = None
        self._leave_announced: float | None = None
        self._leave_msg: Leaving | None = None
        self._join_aim: Point | None = None
        self._joining_since: float | None = None
        self._join_sent = -math.inf
        self.join_requests: dict[int, Point] = {}
        self.reconfig: tuple[Topology, dict[int, Point] | None, str] | None = None
        self.after_switch: dict[int, Point] | None = None
        self.change_text = ""
        self._change_refused_at = -math.inf
        self._requests_seen: set[int] = set()
        self.phase = Phase.STARTING
        self.alive: set[int] = {me}
        self.states: dict[int, State] = {}
        still = Profile(0.0, 0.0, config.v_max, config.a_max)
        f = {u: p for u, p in config.formation.items() if u in self.topo}
        self.committed = _Committed(0, f, dict(f), 0.0, 0.0, still)
        self.targets: dict[int, _Target] = {}
        self.pending: list[int] = []  # accepted targets without a round yet
        self.fold_backlog: list[int] = []
        self.covered_reported: set[int] = set()
        self.round: _Round | None = None  # when coordinator
        self.part: _Part | None = None
        home = config.formation[me]
        self.leg = Leg(home, home, still)
        self.held = False
        self.seq = 0
        self.next_round = 1
        self.next_target_id = 1_000_000 + 1_000 * me
        self._last_retransmit = now
        self._last_decision: Decision | None = None
        self._decided_at = 0.0
        self._decision_sent_at = 0.0
        _ = self.topo.hop_matrix  # computed now, not in the middle of the first round
        self.position: Point = home
        self.velocity: Point = (0.0, 0.0)
        self.link_ok = True
        self.r_plan = config.r_c - config.margin_m

    # -- who is who ------------------------------------------------------------------

    @property
    def coordinator(self) -> int:
        """The coordinator: the lowest live id among the members (-1 if none is heard)."""
        live = [u for u in self.topo.ids if u in self.alive and u not in self.gone]
        return min(live, default=-1)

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

    def routes(self, now: float) -> Routes:
        """This UAV's static routing table over the topology in force."""
        topo = self.topology_at(now)
        table = sorted(topo.routing_table(self.me).items()) if self.me in topo else []
        return Routes(uav=self.me, table=table, version=self.version)

    def _event(self, now: float, code: str, text: str, level: str = "info") -> list[Action]:
        return [
            Publish(Event(t=now, code=code, text=text, uav=self.me, level=level)),  # type: ignore[arg-type]
            Log("warning" if level != "info" else "info", f"{code}: {text}"),
        ]

    # -- inputs ------------------------------------------------------------------------

    def peer_alive(self, uav: int, now: float) -> list[Action]:
        """A peer's liveliness token appeared."""
        if uav not in self.known:
            return self._event(now, "unknown_uav", f"liveliness from unknown UAV {uav}", "warning")
        self.alive.add(uav)
        return []

    def peer_lost(self, uav: int, now: float) -> list[Action]:
        """A peer's liveliness token vanished: a member failed; everyone holds, then recovers."""
        if uav not in self.alive or uav == self.me:
            return []
        self.alive.discard(uav)
        self.join_requests.pop(uav, None)  # a joiner that died asks no more
        last = self.states.pop(uav, None)
        if uav in self.gone or uav not in self.topo:
            return []
        here = (last.x, last.y) if last is not None else self.committed.position(uav, now)
        out: list[Action] = []
        if self.member and uav in self.topology_at(now).neighbors(self.me):
            out.append(Publish(Alarm(t=now, uav=self.me, kind="neighbour_lost", peer=uav)))
        return self._loopback(out + self._member_gone(uav, here, now, "lost"), now)

    def _member_gone(self, uav: int, last: Point, now: float, how: str) -> list[Action]:
        """A member is out (failed or leaving): hold everyone, keep its targets, recover."""
        self.gone[uav] = last
        if not self.member:
            return []
        return self._hold(now, f"UAV {uav} {how}; recovering the topology", requeue=True)

    def set_phase(self, phase: Phase, now: float) -> list[Action]:
        """The flight layer reports a new phase."""
        self.phase = phase
        return []

    def telemetry(self, x: float, y: float, now: float, vx: float = 0.0, vy: float = 0.0) -> None:
        """Own position (local metres) and velocity (m/s, ENU) from the autopilot."""
        self.position = (x, y)
        self.velocity = (vx, vy)

    def link_lost(self, now: float) -> list[Action]:
        """The autopilot link is gone: stop planning and tell the swarm."""
        self.link_ok = False
        self.phase = Phase.LINK_LOST
        out: list[Action] = [Publish(Alarm(t=now, uav=self.me, kind="link_lost"))]
        return out + self._event(now, "link_lost", "autopilot link lost; not planning", "error")

    def link_restored(self, now: float) -> list[Action]:
        """The autopilot answers again."""
        self.link_ok = True
        if self.phase == Phase.LINK_LOST:
            self.phase = Phase.HOLD
        return self._event(now, "link_restored", "autopilot link restored; holding")

    def state(self, now: float, **flight: object) -> State:
        """This UAV's state message; the flight layer adds mode, battery, speed."""
        dest = self.committed.dests.get(self.me, self._join_aim or self.leg.dest)
        cov = coverage({self.me: self.position}, self._target_points(), self.cfg.r_s)[self.me]
        return State(
            uav=self.me,
            t=now,
            phase=self.phase.value,
            x=self.position[0],
            y=self.position[1],
            dest_x=dest[0],
            dest_y=dest[1],
            epoch=self.committed.r,
            version=self.version,
            covered=sorted(cov),
            link_ok=self.link_ok,
            coordinator=self.is_coordinator,
            **flight,  # type: ignore[arg-type]
        )

    def _target_points(self) -> dict[int, Point]:
        return {t.id: (t.x, t.y) for t in self.targets.values()}

    def receive(self, msg: Message, now: float) -> list[Action]:
        """Handle one message from the bus.

        Raises
        ------
        RemoteProtocolError
            For a message that names an unknown UAV or breaks a protocol rule;
            the adapter logs it, publishes an event and carries on.
        """
        return self._loopback(self._dispatch(msg, now), now)

    def _loopback(self, actions: list[Action], now: float) -> list[Action]:
        """Our own round messages concern us too: handle them as if received."""
        out: list[Action] = []
        queue = list(actions)
        while queue:
            a = queue.pop(0)
            out.append(a)
            if isinstance(a, Publish) and isinstance(a.msg, _LOOPBACK):
                queue.extend(self._dispatch(a.msg, now))
        return out

    def _dispatch(self, msg: Message, now: float) -> list[Action]:
        if isinstance(msg, State):
            self._known(msg.uav, "state")
            if msg.uav != self.me:
                self.states[msg.uav] = msg
                self.alive.add(msg.uav)
            return []
        if isinstance(msg, TargetStatus):
            return self._on_target_status(msg)
        if isinstance(msg, RoundStart):
            return self._on_round_start(msg, now)
        if isinstance(msg, KmaBid):
            self._known(msg.uav, "KMA bid")
            if self.round is not None and self.is_coordinator:
                return self._coord_kma(msg, now)
            return []
        if isinstance(msg, RootElected):
            self._known(msg.root, "root")
            return self._on_root(msg, now)
        if isinstance(msg, HelpRequest):
            return self._on_help(msg, now)
        if isinstance(msg, HelpReply):
            return self._on_help_reply(msg, now)
        if isinstance(msg, Tp3Done):
            self._known(msg.root, "TP3 result")
            return self._on_tp3_done(msg, now)
        if isinstance(msg, UlmcBid):
            self._known(msg.uav, "ULMC bid")
            if self.round is not None and self.is_coordinator:
                return self._coord_ulmc(msg, now)
            return []
        if isinstance(msg, Decision):
            return self._on_decision(msg, now)
        if isinstance(msg, Command):
            return self._on_command(msg, now)
        if isinstance(msg, Alarm):
            self._known(msg.uav, "alarm")
            if (
                msg.uav != self.me
                and msg.kind in ("edge", "mode_lost", "link_lost")
                and msg.uav in self.topo
                and msg.uav not in self.gone
            ):
                return self._hold(now, f"{msg.kind.replace('_', ' ')} alarm from UAV {msg.uav}")
            return []
        if isinstance(msg, Leaving):
            return self._on_leaving(msg, now)
        if isinstance(msg, JoinRequest):
            self._known(msg.uav, "join request")
            if self.is_coordinator and msg.uav in self.alive:
                self.join_requests[msg.uav] = (msg.x, msg.y)
            return []
        if isinstance(msg, Reconfigure):
            return self._on_reconfigure(msg, now)
        return []  # Event, Routes, SubmitReply, TargetSubmit: nothing for us to do

    def _known(self, uav: int, what: str) -> None:
        if uav not in self.known:
            raise RemoteProtocolError(f"{what} names unknown UAV {uav}")

    # -- targets -------------------------------------------------------------------------

    def submit(self, sub: TargetSubmit, now: float) -> tuple[SubmitReply, list[Action]]:
        """A target submission (the coordinator's queryable); answers accepted or refused."""
        if not self.is_coordinator:
            return SubmitReply(
                accepted=False, reason=f"not the coordinator (UAV {self.coordinator} is)"
            ), []
        if sub.x is not None and sub.y is not None:
            p = (float(sub.x), float(sub.y))
        else:
            assert sub.lat is not None and sub.lon is not None
            p = to_local(self.cfg.origin, sub.lat, sub.lon)
        tid = sub.target_id
        if tid is not None and tid in self.targets:
            t = self.targets[tid]
            if math.dist((t.x, t.y), p) <= 1e-6:
                return SubmitReply(accepted=True, target_id=tid, seq=t.seq, reason="duplicate"), []
            return self._refuse(now, tid, p, f"target id {tid} is already used elsewhere")
        if not self.cfg.in_area(p):
            return self._refuse(
                now, tid, p, f"({p[0]:.1f}, {p[1]:.1f}) lies outside the operating area"
            )
        if tid is None:
            while self.next_target_id in self.targets:
                self.next_target_id += 1
            tid = self.next_target_id
        self.seq = max([self.seq] + [t.seq for t in self.targets.values()]) + 1
        self.targets[tid] = _Target(tid, p[0], p[1], self.seq)
        self.pending.append(tid)
        status = TargetStatus(target_id=tid, status="accepted", t=now, x=p[0], y=p[1])
        out: list[Action] = [Publish(status), Log("info", f"target {tid} accepted as #{self.seq}")]
        reply = SubmitReply(accepted=True, target_id=tid, seq=self.seq)
        return reply, self._loopback(out + self._coordinate(now), now)

    def _refuse(
        self, now: float, tid: int | None, p: Point, reason: str
    ) -> tuple[SubmitReply, list[Action]]:
        st = TargetStatus(target_id=tid, status="refused", t=now, x=p[0], y=p[1], reason=reason)
        out = [Publish(st), *self._event(now, "target_refused", reason, "warning")]
        return SubmitReply(accepted=False, target_id=tid, reason=reason), out

    def _on_target_status(self, msg: TargetStatus) -> list[Action]:
        if (
            msg.status == "accepted"
            and msg.target_id is not None
            and msg.target_id not in self.targets
        ):
            seq = max([0] + [t.seq for t in self.targets.values()]) + 1
            self.targets[msg.target_id] = _Target(msg.target_id, msg.x, msg.y, seq)
            self.pending.append(msg.target_id)
        elif msg.status == "covered" and msg.target_id is not None:
            self.covered_reported.add(msg.target_id)
        return []

    # -- participant: a round ------------------------------------------------------------

    def _on_round_start(self, m: RoundStart, now: float) -> list[Action]:
        if not self.member or self.leave_reason is not None:
            return []  # outside Ẽ, or on the way out: no part in rounds
        if (self.part is not None and self.part.start.r >= m.r) or m.r <= self.committed.r:
            return []  # a repeat, or already decided
        if self.committed.r < m.after:
            return []  # the decision it builds on has not reached us yet; both are repeated
        if not self.link_ok:
            return []  # without an autopilot we do not plan
        if m.version != self.version:
            raise RemoteProtocolError(
                f"round {m.r} plans under topology version {m.version}, ours is {self.version}"
            )
        base = _xy(m.base)
        if set(base) != set(self.topo.ids):
            raise RemoteProtocolError(f"round {m.r}: base does not list every UAV")
        self.next_round = max(self.next_round, m.r + 1)
        if m.target_id not in self.targets:
            self.targets[m.target_id] = _Target(m.target_id, m.tx, m.ty, len(self.targets) + 1)
        # The target stays pending here until the decision: should the coordinator die
        # mid-round, its successor still has it.
        existing = _xy(m.existing)
        cov = coverage(base, existing, self.cfg.r_s)
        tau = (m.tx, m.ty)
        bid = kma_bid(
            self.me, self.topo, base, anchors(cov), tau, r_s=self.cfg.r_s, r_c=self.cfg.r_c
        )
        runner = TpubRunner(
            m.r, self.me, self.topo, base, cov[self.me], tau, r_plan=self.r_plan, r_s=self.cfg.r_s
        )
        self.part = _Part(
            m, runner, KmaBid(r=m.r, uav=self.me, disturbed=bid.disturbed, distance=bid.distance)
        )
        return [Publish(self.part.kma)]

    def _on_root(self, m: RootElected, now: float) -> list[Action]:
        p = self.part
        if p is None or p.start.r != m.r or p.root is not None:
            return []
        p.root = m.root
        if m.root == self.me:
            return self._tpub_out(p.runner.start_root())
        return []

    def _on_help(self, m: HelpRequest, now: float) -> list[Action]:
        self._known(m.src, "help request")
        if m.dst != self.me:
            return []
        if m.src not in self.topo.neighbors(self.me):
            raise RemoteProtocolError(f"help request from UAV {m.src}, which is not a neighbour")
        p = self.part
        if p is None or p.start.r != m.r:
            return []  # the round start will come first (it is repeated)
        return self._tpub_out(p.runner.on_request(m))

    def _on_help_reply(self, m: HelpReply, now: float) -> list[Action]:
        self._known(m.src, "help reply")
        p = self.part
        if m.dst != self.me or p is None or p.start.r != m.r:
            return []
        return self._tpub_out(p.runner.on_reply(m))

    def _tpub_out(self, msgs: list[HelpRequest | HelpReply | Tp3Done]) -> list[Action]:
        out: list[Action] = []
        for msg in msgs:
            if isinstance(msg, Tp3Done):
                out.append(Publish(msg))
            else:
                out.append(Send(msg.dst, msg))
        return out

    def _on_tp3_done(self, m: Tp3Done, now: float) -> list[Action]:
        out: list[Action] = []
        if self.round is not None and self.is_coordinator and self.round.start.r == m.r:
            out += self._coord_tp3(m, now)
        p = self.part
        if p is None or p.start.r != m.r or p.tp3_done is not None:
            return out
        p.tp3_done = m
        if not m.ok:
            return out
        p.ulmc = self._ulmc_bid(p, now)
        return [*out, Publish(p.ulmc)]

    def _ulmc_bid(self, p: _Part, now: float) -> UlmcBid:
        dest = p.runner.dest
        depart = now + self.cfg.timing.departure_lead_s
        # Alg. 3's minimum move time, from wherever on the running leg we will depart:
        # the distance to dest is convex along that leg, so its ends bound it.
        c = self.committed
        far = max(math.dist(c.starts[self.me], dest), math.dist(c.dests[self.me], dest))
        covers = [
            tid for tid, x, y in p.start.plan_targets if math.dist((x, y), dest) <= self.cfg.r_s
        ]
        return UlmcBid(
            r=p.start.r,
            uav=self.me,
            x=dest[0],
            y=dest[1],
            t_move=far / self.cfg.v_max,
            t_dep=depart,
            covers=covers,
        )

    def _on_decision(self, m: Decision, now: float) -> list[Action]:
        if m.r <= self.committed.r:
            return []
        if m.version < self.version:
            raise RemoteProtocolError(
                f"decision {m.r} is for topology version {m.version}; ours is {self.version}"
            )
        members = set(m.members) if m.version > 0 else set(self.cfg.topology.ids)
        dests = _xy(m.dests)
        starts = _xy(m.starts)
        if set(dests) != members or set(starts) != members:
            raise RemoteProtocolError(f"decision {m.r} does not list every UAV")
        out = self._apply_topology(m, now) if m.version > self.version else []
        c = self.committed
        profile = Profile(m.t_dep, m.t_move * self.cfg.v_max, self.cfg.v_max, self.cfg.a_max)
        if (m.t_dep, m.t_move, starts, dests) == (c.t_dep, c.t_move, c.starts, c.dests):
            before = c.before  # the same plan, repeated by a decision that changed nothing
        elif m.t_brake > 0:
            before = c.braked(m.t_brake)  # the running plan stops, then this one starts
        else:
            before = None
        self.committed = _Committed(
            m.r,
            dests,
            starts,
            m.t_dep,
            m.t_move,
            profile,
            _xy(m.plan_targets),
            list(m.waiting),
            before,
            m.t_brake,
        )
        self.next_round = max(self.next_round, m.r + 1)
        if self.part is not None and self.part.start.r <= m.r:
            self.part = None  # a late decision must not end a newer round
        if m.target_id in self.pending:
            self.pending.remove(m.target_id)
        if self.is_coordinator:
            self._last_decision = m
            self._decided_at = now
        if not self.member:
            return out
        leg = self.committed.leg(self.me)
        if leg == self.leg:
            return out
        # Every decision carries the running plan, so a missed commit is caught up here.
        self.leg = leg
        return out if self.held else [*out, Fly(leg)]

    def _apply_topology(self, m: Decision, now: float) -> list[Action]:
        """A topology change: new members and edges, in force from ``m.t_switch``."""
        try:
            new = Topology(m.members, m.edges)
        except TopologyError as e:
            raise RemoteProtocolError(f"decision {m.r}: {e}") from None
        _ = new.hop_matrix  # now, not in the next round
        if (new.ids, new.edges) != (self.topo.ids, self.topo.edges):
            self.prev_topo = self.topo  # a completed change keeps the one it started from
        self.topo = new
        self.interrupted = False
        self.change_text = m.change.removesuffix(" (completed)")
        self.version, self.t_switch = m.version, m.t_switch
        self.gone = {u: p for u, p in self.gone.items() if u in new}
        self.join_requests = {u: p for u, p in self.join_requests.items() if u not in new}
        what = m.change or "caught up from a later decision"
        text = f"topology version {m.version}: {what}; {len(new)} UAVs, edges {list(new.edges)}"
        out = self._event(now, "topology", text)
        was_member = self.member
        self.member = self.me in new
        if self.member:
            self.held = False  # a change is decided at rest and flown by everyone
            if self.phase in (Phase.HOLD, Phase.JOINING):
                self.phase = Phase.READY
            if not was_member:
                self.joining = False
                self._join_aim = None
                out += self._event(now, "joined", f"UAV {self.me} joined Ẽ")
            return out
        if was_member and self.leave_reason is not None:
            self.phase = Phase.LEFT
            why = f"left the swarm ({self.leave_reason})"
            return [*out, Depart(why, fly_home=self.leave_reason != "autopilot")]
        if was_member:
            self.phase = Phase.LEFT
            out += self._event(now, "removed", "taken out of Ẽ by the swarm; holding", "error")
            return [*out, Hold("removed from the swarm")]
        return out

    # -- coordinator -----------------------------------------------------------------------

    def _ready(self, now: float) -> bool:
        if self.held or self.phase != Phase.READY or self.gone:
            return False
        if now < self.t_switch or self.interrupted:
            return False
        if any(u not in self.alive for u in self.topo.ids):
            return False
        return all(
            uav == self.me
            or (
                (s := self.states.get(uav)) is not None
                and s.phase == Phase.READY.value
                and s.link_ok
            )
            for uav in self.topo.ids
        )

    def _new_round(self) -> int:
        """The next round number: after every round seen and every decision applied."""
        r = max(self.next_round, self.committed.r + 1)
        self.next_round = r + 1
        return r

    def _coordinate(self, now: float) -> list[Action]:
        """Open the next round if the swarm is ready and none is open.

        Topology changes come first, each decided with the swarm at rest:
        recovery from a lost or leaving UAV, the move after a reconfiguration's
        switch, a requested reconfiguration, then arrivals; targets after them.
        """
        if not self.is_coordinator or self.round is not None:
            return []
        if self.gone:
            if self.interrupted:
                return self._coord_complete(now)
            return self._coord_recover(now)
        if not self._ready(now):
            return []
        c = self.committed
        if not c.running(now) and (self.after_switch or self.reconfig or self.join_requests):
            if self.after_switch is not None:
                return self._coord_move(now)
            if self.reconfig is not None:
                return self._coord_reconfigure(now)
            return self._coord_join(now)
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
        t = self.targets[tid]
        base = c.dests
        existing = {k: (v.x, v.y) for k, v in self.targets.items() if v.seq < t.seq}
        plan_targets = {} if kind == "start" else c.plan_targets
        r = self._new_round()
        start = RoundStart(
            r=r,
            after=c.r,
            kind=kind,  # type: ignore[arg-type]
            target_id=tid,
            tx=t.x,
            ty=t.y,
            base=_pack(base),
            existing=_pack(existing),
            plan_targets=_pack(plan_targets),
            version=self.version,
        )
        self.round = _Round(start, now, phase_since=now, repeat=start)
        return [Publish(start)]

    def _coord_kma(self, m: KmaBid, now: float) -> list[Action]:
        rd = self.round
        assert rd is not None
        if m.r != rd.start.r or rd.phase != "kma":
            return []
        rd.kma[m.uav] = m
        if len(rd.kma) < len(self.topo):
            return []
        best = min(rd.kma.values(), key=lambda b: (b.disturbed, b.distance, b.uav))
        rd.root, rd.phase, rd.phase_since = best.uav, "tp3", now
        elected = RootElected(r=rd.start.r, root=best.uav)
        rd.repeat = elected
        return [Publish(elected)]

    def _coord_tp3(self, m: Tp3Done, now: float) -> list[Action]:
        rd = self.round
        assert rd is not None
        if rd.phase != "tp3" or m.root != rd.root:
            return []
        if not m.ok:
            if rd.start.kind == "midway":
                return self._decide_deferred(now, f"TP3 failed: {m.reason}")
            return self._decide_given_up(now, f"TP3 failed: {m.reason}")
        rd.phase, rd.phase_since, rd.repeat = "ulmc", now, m
        return []

    def _coord_ulmc(self, m: UlmcBid, now: float) -> list[Action]:
        rd = self.round
        assert rd is not None
        if m.r != rd.start.r or rd.phase != "ulmc":
            return []
        rd.ulmc[m.uav] = m
        if len(rd.ulmc) < len(self.topo):
            return []
        s = rd.start
        tau = (s.tx, s.ty)
        if s.kind == "midway":
            covered = {tid for b in rd.ulmc.values() for tid in b.covers}
            lost = [tid for tid, _, _ in s.plan_targets if tid not in covered]
            if lost:
                return self._decide_deferred(now, f"target {lost[0]} would no longer be covered")
        c = self.committed
        t_go = max(b.t_dep for b in rd.ulmc.values())
        t_move = max(b.t_move for b in rd.ulmc.values())
        dests = {u: (b.x, b.y) for u, b in rd.ulmc.items()}
        t_brake = 0.0
        if c.running(t_go):
            # Stop the running plan (together, on its common profile), then start this one.
            t_brake = max(t_go, c.t_dep)
            stop = c.braked(t_brake)
            t_dep = stop.profile.t_end
            starts = {u: stop.position(u, t_dep) for u in self.topo.ids}
        else:
            t_dep = t_go
            starts = {u: c.position(u, t_dep) for u in self.topo.ids}
        plan_targets = dict(_xy(s.plan_targets)) if s.kind == "midway" else {}
        plan_targets[s.target_id] = tau
        waiting = [w for w in self.committed.waiting if w[0] != s.target_id]
        d = Decision(
            r=s.r,
            outcome="committed",
            target_id=s.target_id,
            t_dep=t_dep,
            t_move=t_move,
            t_brake=t_brake,
            starts=_pack(starts),
            dests=_pack(dests),
            plan_targets=_pack(plan_targets),
            waiting=waiting,
            **self._topology_fields(),  # type: ignore[arg-type]
        )
        return self._close(d, now)

    def _plan_fields(self) -> dict[str, object]:
        """The running plan, as every decision repeats it."""
        c = self.committed
        return {
            "t_dep": c.t_dep,
            "t_move": c.t_move,
            "starts": _pack(c.starts),
            "dests": _pack(c.dests),
        }

    def _topology_fields(self) -> dict[str, object]:
        """The topology in force, as every decision repeats it (empty for the configured one)."""
        if self.version == 0:
            return {}
        return {
            "version": self.version,
            "members": list(self.topo.ids),
            "edges": list(self.topo.edges),
            "t_switch": self.t_switch,
        }

    def _decide_deferred(self, now: float, reason: str, outcome: str = "deferred") -> list[Action]:
        """Close the round; its target waits for the swarm to stop (Alg. 4) or for a change."""
        rd = self.round
        assert rd is not None
        s = rd.start
        waiting = list(self.committed.waiting)
        if all(w[0] != s.target_id for w in waiting):
            waiting.append((s.target_id, s.tx, s.ty))  # a retried waiting target keeps its place
        d = Decision(
            r=s.r,
            outcome=outcome,  # type: ignore[arg-type]
            target_id=s.target_id,
            **self._plan_fields(),  # type: ignore[arg-type]
            plan_targets=_pack(self.committed.plan_targets),
            waiting=waiting,
            reason=reason,
            **self._topology_fields(),  # type: ignore[arg-type]
        )
        st = TargetStatus(
            target_id=s.target_id, status="waiting", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [*self._close(d, now), Publish(st)]

    def _decide_given_up(self, now: float, reason: str, outcome: str = "given_up") -> list[Action]:
        rd = self.round
        assert rd is not None
        s = rd.start
        waiting = [w for w in self.committed.waiting if w[0] != s.target_id]
        d = Decision(
            r=s.r,
            outcome=outcome,  # type: ignore[arg-type]
            target_id=s.target_id,
            **self._plan_fields(),  # type: ignore[arg-type]
            plan_targets=_pack(self.committed.plan_targets),
            waiting=waiting,
            reason=reason,
            **self._topology_fields(),  # type: ignore[arg-type]
        )
        st = TargetStatus(
            target_id=s.target_id, status="given_up", t=now, x=s.tx, y=s.ty, reason=reason
        )
        return [
            *self._close(d, now),
            Publish(st),
            *self._event(now, outcome, f"target {s.target_id}: {reason}", "warning"),
        ]

    def _abort(self, now: float, reason: str, *, requeue: bool = False) -> list[Action]:
        """Close the open round with nothing applied; ``requeue`` keeps its target waiting."""
        if requeue:
            return self._decide_deferred(now, f"plan abandoned: {reason}", "aborted")
        return self._decide_given_up(now, f"plan abandoned: {reason}", "aborted")

    def _close(self, d: Decision, now: float) -> list[Action]:
        self.round = None
        return [Publish(d)]

    def _coord_tick(self, now: float) -> list[Action]:
        out: list[Action] = []
        rd = self.round
        tm = self.cfg.timing
        if rd is not None:
            missing: list[int] = []
            if rd.phase == "kma":
                missing = [u for u in self.topo.ids if u not in rd.kma]
            elif rd.phase == "ulmc":
                missing = [u for u in self.topo.ids if u not in rd.ulmc]
            blind = [
                u
                for u, st in self.states.items()
                if not st.link_ok and u in self.topo and u not in self.gone
            ]
            if blind or not self.link_ok:
                return self._abort(now, f"UAV(s) {blind or [self.me]} lost their autopilot")
            if missing and now - rd.phase_since > tm.bid_timeout_s:
                return self._abort(now, f"no {rd.phase.upper()} bid from UAV(s) {missing}")
            if rd.phase == "tp3" and now - rd.phase_since > tm.tp3_timeout_s:
                return self._abort(now, f"TP3 did not finish within {tm.tp3_timeout_s:g} s")
            if rd.repeat is not None and now - self._last_retransmit >= tm.retransmit_s:
                out.append(Publish(rd.repeat))
        if self._last_decision is not None:
            # The swarm's state, for anyone who missed it: often at first, then now and then.
            gap = tm.retransmit_s if now - self._decided_at < 3.0 else 2.0
            if now - self._decision_sent_at >= gap:
                self._decision_sent_at = now
                out.append(Publish(self._last_decision))
        out += self._report_covered(now)
        return out + self._coordinate(now)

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

    # -- coordinator: topology changes (paper §5) -------------------------------------------

    def _at_rest(self, now: float) -> dict[int, Point] | None:
        """Every remaining member's reported position, if all are heard and standing still."""
        tm = self.cfg.timing
        moving = now < self.t_switch and not self.interrupted
        if moving or math.hypot(*self.velocity) > tm.rest_speed_m_s:
            return None
        out: dict[int, Point] = {self.me: self.position}
        for u in self.topo.ids:
            if u == self.me or u in self.gone:
                continue
            st = self.states.get(u)
            if (
                st is None
                or now - st.t > 1.0
                or not st.link_ok
                or st.version != self.version
                or math.hypot(st.vx, st.vy) > tm.rest_speed_m_s
            ):
                return None
            out[u] = (st.x, st.y)
        return out

    def _range_for(self, topo: Topology, pos: dict[int, Point]) -> float:
        """The range to plan a change with: r_c - margin, or the longest edge flown if longer."""
        longest = max(
            (
                math.dist(pos[a], pos[b])
                for a, b in topo.edges
                if a in pos and b in pos and a not in self.gone and b not in self.gone
            ),
            default=0.0,
        )
        return min(self.cfg.r_c, max(self.r_plan, longest + 1e-6))

    def _change(
        self,
        now: float,
        new: Topology,
        starts: dict[int, Point],
        dests: dict[int, Point],
        change: str,
        reason: str = "",
    ) -> list[Action]:
        """Decide a topology change: fly starts -> dests under the old edges, then switch."""
        longest, t_dep, t_move = self._move(now, starts, dests)
        t_switch = Profile(t_dep, longest, self.cfg.v_max, self.cfg.a_max).t_end
        plan_targets = {} if longest > 0 else dict(self.committed.plan_targets)
        d = Decision(
            r=self._new_round(),
            outcome="topology",
            target_id=-1,
            t_dep=t_dep,
            t_move=t_move,
            starts=_pack(starts),
            dests=_pack(dests),
            plan_targets=_pack(plan_targets),
            waiting=self._requeued() if longest > 0 else list(self.committed.waiting),
            reason=reason,
            version=self.version + 1,
            members=list(new.ids),
            edges=list(new.edges),
            t_switch=t_switch,
            change=change,
        )
        return self._close(d, now)

    def _move(
        self, now: float, starts: dict[int, Point], dests: dict[int, Point]
    ) -> tuple[float, float, float]:
        """A coordinator-planned move: longest leg (m), departure, and move time at v_max."""
        longest = max((math.dist(starts[u], dests[u]) for u in dests), default=0.0)
        return longest, now + self.cfg.timing.departure_lead_s, longest / self.cfg.v_max

    def _refuse_change(self, now: float, code: str, text: str) -> list[Action]:
        """A change that cannot be made now: say so (at most every few seconds) and hold on."""
        if now - self._change_refused_at < 5.0:
            return []
        self._change_refused_at = now
        return self._event(now, code, text, "error")

    def _coord_complete(self, now: float, pos: dict[int, Point] | None = None) -> list[Action]:
        """Finish a change whose move a hold cut short, from where everyone stopped.

        The stops lie on the move's straight legs at a common fraction, so
        the rest of the way keeps the same old edges (Theorem 4); lost UAVs
        stay where they are.
        """
        pos = pos or self._at_rest(now)
        if pos is None:
            return []
        full = {**pos, **{u: p for u, p in self.gone.items() if u in self.topo}}
        dests = {v: (full[v] if v in self.gone else self.committed.dests[v]) for v in self.topo.ids}
        return self._change(
            now, self.topo, full, dests, f"{self.change_text} (completed)", "its move was held"
        )

    def _coord_recover(self, now: float) -> list[Action]:
        """Alg. 5 for the lowest-id gone UAV, from the positions where everyone braked."""
        pos = self._at_rest(now)
        if pos is None:
            return []
        u = min(self.gone)
        full = {**pos, **self.gone}
        r = self._range_for(self.topo, full)
        try:
            rec = recover(self.topo, full, u, r_c=r, v_max=self.cfg.v_max, last=self.gone[u])
        except PlannerError as e:
            return self._refuse_change(now, "recovery_failed", f"recovery of UAV {u}: {e}")
        starts = {v: full[v] for v in rec.topology.ids}
        # another lost UAV cannot fly: it stays where it was (its edges are not watched)
        dests = {v: (full[v] if v in self.gone else p) for v, p in rec.positions.items()}
        links = ", ".join(f"({a}, {b})" for a, b in rec.links) or "none"
        return self._change(
            now,
            rec.topology,
            starts,
            dests,
            f"UAV {u} left",
            f"hub {rec.hub}, links {links}, {rec.steps} steps of Alg. 5",
        )

    def _coord_join(self, now: float) -> list[Action]:
        """Admit the lowest-id UAV asking to join, as a leaf of the nearest member (§5)."""
        pos = self._at_rest(now)
        if pos is None:
            return []
        u = min(self.join_requests)
        p = self.join_requests.pop(u)
        if u in self.topo:
            return self._event(now, "join_refused", f"UAV {u} is already a member", "warning")
        dests = dict(self.committed.dests)
        try:
            arrival = join(self.topo, dests, u, p, r_c=self.r_plan)
        except PlannerError as e:
            return self._event(now, "join_refused", f"UAV {u}: {e}", "warning")
        assert arrival.parent is not None
        if math.dist(pos[arrival.parent], p) > self.r_plan:
            return self._event(
                now, "join_refused", f"UAV {u}: its parent {arrival.parent} is out of range"
            )
        dests[u] = p
        return self._change(
            now, arrival.topology, dests, dests, f"UAV {u} joined", f"leaf of {arrival.parent}"
        )

    def _on_reconfigure(self, m: Reconfigure, now: float) -> list[Action]:
        """A request for a new topology Ẽ': checked now, carried out at rest."""
        if not self.is_coordinator or (m.request and m.request in self._requests_seen):
            return []
        if m.request:
            self._requests_seen.add(m.request)
        try:
            new = Topology(self.topo.ids, m.edges)
        except TopologyError as e:
            why = f"not a tree over the UAVs: {e}"
            return self._event(now, "reconfigure_refused", why, "warning")
        targets = _xy(m.positions) if m.positions else None
        if targets is not None:
            if set(targets) != set(self.topo.ids):
                return self._event(
                    now, "reconfigure_refused", "positions must list every UAV", "warning"
                )
            outside = [u for u, p in targets.items() if not self.cfg.in_area(p)]
            bad = new.violations(targets, self.r_plan)
            if outside or bad:
                why = (
                    f"positions of {outside} lie outside the operating area"
                    if outside
                    else f"edge ({bad[0][0]}, {bad[0][1]}) is {bad[0][2]:.1f} m at the positions, "
                    f"over r_c - margin = {self.r_plan:g} m"
                )
                return self._event(now, "reconfigure_refused", why, "warning")
        self.reconfig = (new, targets, m.method)
        text = f"to edges {list(new.edges)} by {m.method}" + (
            ", then to the given positions" if targets else ""
        )
        return self._event(now, "reconfigure_accepted", text)

    def _coord_reconfigure(self, now: float) -> list[Action]:
        """§5.2: move where Ẽ and Ẽ' both hold (shrink or solver), switch; the targets after."""
        pos = self._at_rest(now)
        if pos is None or self.reconfig is None:
            return []
        new, targets, method = self.reconfig
        self.reconfig = None
        try:
            rc = reconfigure(
                self.topo,
                new,
                pos,
                r_c=self._range_for(self.topo, pos),
                v_max=self.cfg.v_max,
                method=method,  # type: ignore[arg-type]
            )
        except PlannerError as e:
            return self._event(now, "reconfigure_refused", f"{method}: {e}", "error")
        self.after_switch = targets
        return self._change(
            now,
            new,
            pos,
            rc.at_switch,
            f"reconfiguration ({rc.method})",
            f"L1 distance {rc.objective:.1f} m to the switch",
        )

    def _coord_move(self, now: float) -> list[Action]:
        """After a reconfiguration's switch, fly to the requested positions under Ẽ'."""
        pos = self._at_rest(now)
        if pos is None or self.after_switch is None:
            return []
        dests, self.after_switch = self.after_switch, None
        _, t_dep, t_move = self._move(now, pos, dests)
        d = Decision(
            r=self._new_round(),
            outcome="committed",
            target_id=-1,
            t_dep=t_dep,
            t_move=t_move,
            starts=_pack(pos),
            dests=_pack(dests),
            plan_targets=[],
            waiting=self._requeued(),
            reason="reconfiguration: to the given positions",
            **self._topology_fields(),  # type: ignore[arg-type]
        )
        return self._close(d, now)

    # -- leaving and joining ---------------------------------------------------------------

    def leave(self, now: float, reason: str) -> list[Action]:
        """This UAV is to leave (``commanded``, ``battery``, ``autopilot``); announced when safe.

        A commanded leave waits for the running plan and round to end; the
        others go at once. The announcement repeats until the swarm's
        recovery decision takes this UAV out, or ``leave_timeout_s``.
        """
        if not self.member or self.leave_reason is not None:
            return []
        self.leave_reason = reason
        return self._event(now, "leaving", f"UAV {self.me} leaves the swarm ({reason})", "warning")

    def autopilot_failed(self, now: float) -> list[Action]:
        """The autopilot has been silent for ``autopilot_fail_s``: leave the swarm."""
        return self.leave(now, "autopilot")

    def _leaving_tick(self, now: float) -> list[Action]:
        if self.phase == Phase.LEFT or self.leave_reason is None:
            return []
        if self._leave_announced is None:
            if self.leave_reason == "commanded" and (
                self.part is not None or self.committed.running(now) or self.round is not None
            ):
                return []
            neighbours = self.topology_at(now).neighbors(self.me)
            self._leave_msg = Leaving(
                t=now,
                uav=self.me,
                x=self.position[0],
                y=self.position[1],
                reason=self.leave_reason,  # type: ignore[arg-type]
                neighbours=[(v, self.cfg.uav(v).address) for v in neighbours],
            )
            self._leave_announced = now
            out: list[Action] = []
            if self.leave_reason != "autopilot":
                out.append(Hold("leaving: stay at the announced position"))
            self.held = True
            self.phase = Phase.LEAVING
            self.gone[self.me] = self.position
            self.part = None
            self.round = None  # a coordinator that leaves hands over: its successor aborts nothing
            return [*out, Publish(self._leave_msg)]
        if now - self._leave_announced > self.cfg.timing.leave_timeout_s:
            self.phase = Phase.LEFT
            why = f"no recovery decision within {self.cfg.timing.leave_timeout_s:g} s; leaving"
            return [
                *self._event(now, "left", why, "warning"),
                Depart(f"left the swarm ({self.leave_reason})", self.leave_reason != "autopilot"),
            ]
        if now - self._last_retransmit >= self.cfg.timing.retransmit_s and self._leave_msg:
            return [Publish(self._leave_msg)]
        return []

    def _on_leaving(self, m: Leaving, now: float) -> list[Action]:
        self._known(m.uav, "leaving")
        if m.uav == self.me or m.uav in self.gone or m.uav not in self.topo:
            return []
        return self._member_gone(m.uav, (m.x, m.y), now, f"leaves ({m.reason})")

    def _rendezvous(self) -> Point:
        """Where a joining UAV waits: half the planning range from the nearest member."""
        dests = self.committed.dests
        here = self.position
        nearest = min(dests, key=lambda u: (math.dist(dests[u], here), u))
        p = dests[nearest]
        d = math.dist(p, here)
        reach = 0.5 * self.r_plan
        if d <= reach:
            return here
        return (p[0] + reach * (here[0] - p[0]) / d, p[1] + reach * (here[1] - p[1]) / d)

    def _joining_tick(self, now: float) -> list[Action]:
        if self.member or not self.joining or self.phase not in (Phase.READY, Phase.JOINING):
            return []
        if self.phase == Phase.READY:
            self.phase = Phase.JOINING  # in the air, at the waiting point
            self._joining_since = now
            return []
        assert self._joining_since is not None
        if now - self._joining_since < 2.5 and self.committed.r == 0:
            return []  # the coordinator repeats its decision every 2 s: learn the swarm first
        aim = self._rendezvous()
        out: list[Action] = []
        if self._join_aim is None or math.dist(aim, self._join_aim) > 1.0:
            self._join_aim = aim
            d = math.dist(self.position, aim)
            if d > 0.5:
                v = self.cfg.v_max
                self.leg = Leg(self.position, aim, Profile(now + 0.2, d, v, self.cfg.a_max))
                out.append(Fly(self.leg))
        tm = self.cfg.timing
        arrived = math.dist(self.position, self._join_aim) <= tm.arrival_tolerance_m
        still = math.hypot(*self.velocity) <= tm.rest_speed_m_s
        if arrived and still and now - self._join_sent >= 4 * tm.retransmit_s:
            self._join_sent = now
            out.append(
                Publish(JoinRequest(t=now, uav=self.me, x=self.position[0], y=self.position[1]))
            )
        return out

    # -- time ------------------------------------------------------------------------------

    def tick(self, now: float) -> list[Action]:
        """Advance time: retransmissions, timeouts, the coordinator's work."""
        return self._loopback(self._tick(now), now)

    def _tick(self, now: float) -> list[Action]:
        out: list[Action] = self._leaving_tick(now) + self._joining_tick(now)
        if self.is_coordinator:
            out += self._coord_tick(now)
        if now - self._last_retransmit >= self.cfg.timing.retransmit_s:
            self._last_retransmit = now
            p = self.part
            if p is not None:
                if p.root is None:
                    out.append(Publish(p.kma))
                req = p.runner.pending_request()
                if req is not None:
                    out.append(Send(req.dst, req))
                if p.runner.done is not None:
                    out.append(Publish(p.runner.done))  # until the decision: others bid on it
                if p.ulmc is not None:
                    out.append(Publish(p.ulmc))
        return out

    # -- holds and commands -------------------------------------------------------------

    def _hold(self, now: float, reason: str, *, requeue: bool = False) -> list[Action]:
        if self.held or not self.member:
            return []
        self.held = True
        if self.phase == Phase.READY:
            self.phase = Phase.HOLD
        if now < self.t_switch:
            # A change's move cut short: its new edges may not hold where we stop, so they do
            # not come into force; the coordinator completes the move once everyone is at rest.
            self.interrupted = True
        out: list[Action] = [Hold(reason), *self._event(now, "hold", reason, "warning")]
        if self.round is not None and self.is_coordinator:
            out += self._abort(now, reason, requeue=requeue)
        return out

    def edge_alarm(self, peer: int, length: float, now: float) -> list[Action]:
        """The safety monitor saw an edge past the guard band: alarm the swarm and hold."""
        alarm = Alarm(t=now, uav=self.me, kind="edge", peer=peer, length=length)
        hold = self._hold(now, f"edge ({self.me}, {peer}) is {length:.1f} m")
        return self._loopback([Publish(alarm), *hold], now)

    def mode_lost(self, now: float) -> list[Action]:
        """The autopilot left the setpoint mode by itself (a failsafe): alarm the swarm and hold."""
        alarm = Alarm(t=now, uav=self.me, kind="mode_lost")
        hold = self._hold(now, "the autopilot left the setpoint mode")
        return self._loopback([Publish(alarm), *hold], now)

    def _on_command(self, m: Command, now: float) -> list[Action]:
        if m.uav is not None and m.uav != self.me:
            self._known(m.uav, "command")
            return []
        if m.cmd == "hold":
            return self._hold(now, "hold commanded")
        if m.cmd == "resume":
            return self._resume(now)
        if m.cmd == "leave":
            return self.leave(now, "commanded")
        return self._event(now, "command", f"{m.cmd} is handled by the flight layer")

    def _resume(self, now: float) -> list[Action]:
        """Leave a hold: the swarm stands where it braked; that becomes the committed state."""
        if not self.held:
            return []
        here = {u: (s.x, s.y) for u, s in self.states.items() if u in self.topo}
        here[self.me] = self.position
        in_force = [e for e in self.topology_at(now).edges if set(e) <= set(here)]
        if set(here) != set(self.topo.ids) or any(
            math.dist(here[a], here[b]) > self.cfg.r_c for a, b in in_force
        ):
            return self._event(
                now, "resume_refused", "not every UAV is heard, or an edge is over r_c", "warning"
            )
        self.held = False
        self.phase = Phase.READY
        if not self.is_coordinator:
            return []
        if self.interrupted:
            return self._coord_complete(now, here)  # the change's move goes on from here
        if self.round is not None:
            self.round = None
        r = self._new_round()
        d = Decision(
            r=r,
            outcome="committed",
            target_id=-1,
            t_dep=now,
            t_move=0.0,
            starts=_pack(here),
            dests=_pack(here),
            plan_targets=[],
            waiting=self._requeued(),
            **self._topology_fields(),  # type: ignore[arg-type]
        )
        return self._close(d, now)

    def _requeued(self) -> list[XY]:
        """The waiting targets and the running plan's uncovered ones: planned again later."""
        c = self.committed
        extra = [(t, *p) for t, p in c.plan_targets.items() if t not in self.covered_reported]
        return list(c.waiting) + [w for w in extra if all(w[0] != v[0] for v in c.waiting)]

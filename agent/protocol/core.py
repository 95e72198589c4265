"""The swarm protocol of one agent, sans-IO: typed inputs and time in, actions out.

Theory of operation
-------------------
Targets are planned one *round* at a time, in an order every UAV agrees on.
The *coordinator* — the lowest id among the live members, so no election is
needed — accepts targets (:meth:`SwarmProtocol.submit`), gives each a
sequence number and opens rounds; it never plans for anyone. A round for
target τ runs ``RoundStart`` (naming the KMA root, which the coordinator
computed) → TP3 (``HelpRequest`` / ``HelpReply`` between Ẽ-neighbours,
``Tp3Done`` with every destination) → ``Decision`` (the coordinator computed
the ULMC bids; ``docs/protocol.md``). Nothing is applied before
the decision, a decision carries the whole resulting state, and every UAV
checks it before flying it (:func:`.checks.problem`).

The parts are objects composed over one shared view
(:class:`.view.SwarmView`), each given the view and the parts below it only:
:mod:`.backing` (who may decide a recovery), :mod:`.targets`,
:mod:`.topology` (§5) and :mod:`.membership` (our own leave and join),
:mod:`.rounds` and :mod:`.coordinator`, :mod:`.commands`, :mod:`.participant`,
:mod:`.inbox` (messages) and :mod:`.inputs` (the flight layer's reports).
:class:`SwarmProtocol` is the facade that owns them. The agent's state is the
two enums of :mod:`.states`, changed only through its transition table.

:meth:`SwarmProtocol.tick` owns every timer that decides something:
start-up listening, autopilot loss, battery, neighbour silence, fault
clearance, a swarm that vanished, and the wait for landing after a
departure. The node only shuttles typed inputs in and actions out.
"""

from __future__ import annotations

import math

from agent.config import SwarmConfig
from agent.messages import Alarm, SubmitReply, TargetSubmit
from agent.protocol.actions import Action, Depart, Launch, Publish, Send, Stop
from agent.protocol.backing import Backing
from agent.protocol.commands import Commands
from agent.protocol.coordinator import Coordinator
from agent.protocol.inbox import Inbox
from agent.protocol.inputs import Inputs
from agent.protocol.membership import OwnMembership
from agent.protocol.participant import Participant
from agent.protocol.records import Snapshot, pack
from agent.protocol.rounds import Rounds
from agent.protocol.states import HoldCause, Input, Membership, Motion
from agent.protocol.targets import Targets
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView

__all__ = ["SwarmProtocol"]

_FLYING = (Motion.READY, Motion.MOVING, Motion.HOLD)

_UNSETTLED = ("link_lost", "leaving", "left", "starting", "standby", "landing")
"""Reported phases that keep a fault hold from ending by itself."""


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
        self.view = SwarmView(config, me, now=now, join=join)
        """The shared state, for the adapters to read (never to write)."""
        v = self.view
        self.backing = Backing(v)
        self.queue = Targets(v)
        self.changes = TopologyChanges(v, self.backing, self.queue)
        self.own = OwnMembership(v, self.changes)
        self.rounds = Rounds(v, self.queue)
        self.coord = Coordinator(v, self.backing, self.queue, self.changes, self.rounds)
        self.participant = Participant(v, self.coord, self.changes)
        self.commands = Commands(
            v, self.backing, self.queue, self.changes, self.own, self.rounds, self.coord
        )
        self.inbox = Inbox(
            v,
            self.backing,
            self.queue,
            self.changes,
            self.own,
            self.commands,
            self.rounds,
            self.coord,
            self.participant,
        )
        self.inputs = Inputs(v, self.backing, self.changes, self.own, self.coord, self.inbox)
        self._stopped = False
        self.silence_alarmed: dict[int, float] = {}
        # what the adapters call, each input to the part that takes it
        self.receive = self.inbox.receive
        self.peer_alive = self.inputs.peer_alive
        self.peer_lost = self.inputs.peer_lost
        self.connected = self.inputs.connected
        self.formed = self.inputs.formed
        self.launch_failed = self.inputs.launch_failed
        self.telemetry = self.inputs.telemetry
        self.link_lost = self.inputs.link_lost
        self.link_restored = self.inputs.link_restored
        self.autopilot_link = self.inputs.autopilot_link
        self.clock = self.inputs.clock
        self.taken_over = self.inputs.taken_over
        self.edge_alarm = self.inputs.edge_alarm
        self.state = self.inputs.state
        self.routes = v.routes
        self.guarded_neighbors = v.guarded_neighbors
        self.full_rate_peers = v.full_rate_peers
        self.topology_at = v.topology_at
        self.ready = self.coord.ready
        self.unready = self.rounds.unready
        self.event = v.event

    def submit(
        self, sub: TargetSubmit, now: float, sender: str
    ) -> tuple[SubmitReply, list[Action]]:
        """A target submission from ground station ``sender`` (the coordinator's queryable);
        answers accepted or refused."""
        reply, actions = self.queue.submit(sub, now, sender)
        if reply.accepted and reply.reason != "duplicate":
            actions += self.coord.coordinate(now)
        return reply, self.inbox.loopback(actions, now)

    def computed(self, token: int, result: object, now: float) -> list[Action]:
        """A :class:`~agent.protocol.actions.Compute` job's result, with ``now`` read after it.

        ``result`` is what the job returned, or what it raised. A result no
        open round asks for (a stale or unknown token: the round ended, or the
        motion was planned again) is logged and ignored.
        """
        return self.inbox.loopback(self.rounds.coord_computed(token, result, now), now)

    def snapshot(self) -> Snapshot:
        """This agent's protocol state, frozen: what tests and status views read."""
        v = self.view
        c = v.committed
        return Snapshot(
            me=v.me,
            membership=v.st.membership,
            motion=v.st.motion,
            phase=v.st.phase,
            hold_cause=v.st.cause.value,
            coordinator=v.coordinator,
            is_coordinator=v.is_coordinator,
            version=v.version,
            members=tuple(v.topo.ids),
            edges=tuple(v.topo.edges),
            gone=tuple(sorted(v.gone)),
            committed_r=c.r,
            dests=tuple(pack(c.dests)),
            pending=tuple(v.pending),
            waiting=tuple(w[0] for w in c.waiting),
            plan_targets=tuple(sorted(c.plan_targets)),
            final=tuple(sorted(v.final.items())),
            round_phase=v.round.phase if v.round is not None else None,
            in_round=v.part is not None,
            link_ok=v.link_ok,
            interrupted=v.interrupted,
            leg=v.leg,
            member=v.member,
            held=v.held,
            position=v.position,
            velocity=v.velocity,
            alive=tuple(sorted(v.alive)),
            heard=tuple(sorted(v.heard.items())),
            states=tuple(st for _, st in sorted(v.states.items())),
            quorum=v.quorum(),
            backs=self.backing.backs,
            departed=self.inbox.departed,
            clock_off=v.clock_off,
            targets=tuple((t.id, t.x, t.y, t.seq) for _, t in sorted(v.targets.items())),
            open_targets=self.queue.open_targets(),
            in_view_sent=tuple(sorted(self.inputs.in_view_sent)),
            join_requests=tuple(sorted(v.join_requests)),
            t_switch=v.t_switch,
            round_r=v.round.start.r if v.round is not None else None,
            round_root=v.round.root if v.round is not None else None,
            round_planning=(
                v.round.planning.token
                if v.round is not None and v.round.planning is not None
                else None
            ),
            plan_s=self.rounds.plan_s,
            braked_transitions=self.rounds.braked_transitions,
            part_r=v.part.start.r if v.part is not None else None,
            part_dest=v.part.runner.dest if v.part is not None else None,
            part_done=v.part.runner.done if v.part is not None else None,
            starts=tuple(pack(c.starts)),
            t_dep=c.t_dep,
            t_move=c.t_move,
            plan_end=c.profile.t_end,
            profile=c.profile,
            blend=c.blend,
            blend_end=c.blend_end,
        )

    # -- time ------------------------------------------------------------------------------

    def tick(self, now: float) -> list[Action]:
        """Advance time: timers, retransmissions, timeouts, the coordinator's work."""
        # the recovery backing's release timer (also kept by state, coordinate)
        self.backing.back(now)
        out = self._timers(now)
        out += self.own.leaving_tick(now) + self.own.joining_tick(now)
        out += self.inputs.sense(now)  # before the coordinator's covered reports of this tick
        if self.view.is_coordinator:
            out += self.coord.coord_tick(now)
        if now - self.view.last_retransmit >= self.view.cfg.timing.retransmit_s:
            self.view.last_retransmit = now
            p = self.view.part
            if p is not None:
                req = p.runner.pending_request()
                if req is not None:
                    out.append(Send(req.dst, req))
                if p.runner.done is not None:
                    out.append(Publish(p.runner.done))  # until the decision: it decides on it
        self._sync_motion(now)
        return self.inbox.loopback(out, now)

    def _sync_motion(self, now: float) -> None:
        """READY while standing, MOVING while a leg runs."""
        running = now < self.view.leg.t_end and (
            self.view.leg.start != self.view.leg.dest
            or self.view.leg.before is not None
            or self.view.leg.blending
        )
        if self.view.st.motion is Motion.READY and running:
            self.view.st.apply(Input.PLAN_STARTED)
        elif self.view.st.motion is Motion.MOVING and not running:
            self.view.st.apply(Input.PLAN_ENDED)

    def _timers(self, now: float) -> list[Action]:
        tm = self.view.cfg.timing
        out: list[Action] = []
        if self._stopped:
            return out
        if (
            self.view.st.motion is Motion.STANDBY  # connected: Flight.launch needs it
            and (self.view.cfg.autostart or self.view.joining)
            and self.view.link_ok  # a gap before launch: launched once the link is back
            and now - self.view.created >= tm.startup_listen_s
        ):
            if self.view.clock_off is not None:
                return self.view.clock_refusal(now, "not launching")  # stays put; retried next tick
            self.view.st.apply(Input.LAUNCH)
            out.append(Launch())
        if (
            self.inputs.link_lost_since is not None
            and now - self.inputs.link_lost_since > tm.autopilot_fail_s
        ):
            out += self.own.leave(now, "autopilot")
        low = (
            self.view.cfg.battery_leave > 0
            and 0 <= self.inputs.battery <= self.view.cfg.battery_leave
        )
        if low and self.view.st.motion in _FLYING:
            out += self.own.leave(now, "battery")
        if self.view.st.membership is Membership.MEMBER and self.view.st.motion in _FLYING:
            out += self._neighbour_silence(now)
            if self.view.st.motion is Motion.HOLD and self.view.st.cause is HoldCause.FAULT:
                out += self._fault_cleared(now)
        in_air = self.view.st.motion in _FLYING and self.view.st.membership is not Membership.LEFT
        if (
            in_air
            and len(self.view.configured) > 1
            and now - self.inbox.last_peer_heard > tm.alone_timeout_s
        ):
            out += self._alone(now)
        if self.inbox.departed is not None:
            since, home = self.inbox.departed
            landed = not self.inputs.armed or not self.view.link_ok
            if landed or now - since > tm.depart_timeout_s:
                self._stopped = True
                out.append(Stop(0 if home else 3, "departed"))
        return out

    def _neighbour_silence(self, now: float) -> list[Action]:
        """A neighbour unheard for ``neighbor_timeout_s``: alarm and hold, whatever others say.

        The clock starts again with each decision applied (its coordinator
        heard everyone just before). Standing still with no plan to fly, a
        silence only blocks what follows (no round, no resume): braking there
        changes nothing, and a coordinator busy computing a change is silent
        for a moment.
        """
        if self.view.formed_at is None:
            return []
        out: list[Action] = []
        timeout = self.view.cfg.timing.neighbor_timeout_s
        flying = (
            self.view.st.motion is Motion.MOVING
            or now < self.view.t_switch
            or self.view.committed.running(now)
        )
        for v in self.view.guarded_neighbors(now):
            last = max(
                self.view.heard.get(v, -math.inf), self.view.formed_at, self.participant.applied_at
            )
            if now - last <= timeout:
                continue
            self.view.fault_at = now
            if not flying or now - self.silence_alarmed.get(v, -math.inf) < 1.0:
                continue
            self.silence_alarmed[v] = now
            out.append(Publish(Alarm(t=now, uav=self.view.me, kind="neighbour_silent", peer=v)))
            out += self.coord.hold(now, f"no state from neighbour {v} for {now - last:.1f} s")
        return out

    def _fault_cleared(self, now: float) -> list[Action]:
        """A fault hold ends by itself once everyone is heard, settled, at rest and in range."""
        tm = self.view.cfg.timing
        if self.view.gone or not self.view.link_ok or now - self.view.fault_at < tm.fault_clear_s:
            return []
        if self.backing.ahead():
            return []  # the swarm flies a later topology: its decision comes first
        for u in self.view.topo.ids:
            if u == self.view.me:
                continue
            st = self.view.states.get(u)
            heard = self.view.heard.get(u, -math.inf)
            if st is None or now - heard > self.view.stale_after_s(u, now) or not st.link_ok:
                return []
            if st.phase in _UNSETTLED:
                return []
            if math.hypot(st.vx, st.vy) > tm.rest_speed_m_s:
                return []  # still halting (see below)
        if math.hypot(*self.view.velocity) > tm.rest_speed_m_s:
            # the resumption plan starts everyone where they are, at rest: flown while the
            # swarm still halts, every autopilot stops dead and overshoots by v^2 / 2a
            return []
        return self.commands.resume(now, auto=True)

    def _alone(self, now: float) -> list[Action]:
        """No peer heard for ``alone_timeout_s``: there is no swarm left to fly with; go home."""
        why = f"no peer heard for {self.view.cfg.timing.alone_timeout_s:g} s; returning to launch"
        out = self.view.event(now, "alone", why, "error")
        if self.view.st.membership is Membership.MEMBER:
            self.view.leave_reason = "alone"
            self.view.st.apply(Input.LEAVE)
        self.view.st.apply(Input.LEAVE_DONE)
        self.view.gone[self.view.me] = self.view.position
        return [*out, Depart(why, fly_home=True)]

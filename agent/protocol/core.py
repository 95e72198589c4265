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
checks it before flying it (:func:`.decisions.problem`).

The parts live in their own modules over one shared view
(:class:`.view.SwarmView`): :mod:`.backing` (who may decide a recovery),
:mod:`.topology` (§5), :mod:`.coordinator` (its
rounds' ends in :mod:`.rounds`),
:mod:`.participant`, :mod:`.inbox` (messages and commands) and
:mod:`.inputs` (the flight layer's reports). The agent's state is the two
enums of :mod:`.states`, changed only through its transition table.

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
from agent.protocol.inputs import Inputs
from agent.protocol.states import HoldCause, Input, Membership, Motion

__all__ = ["SwarmProtocol"]

_FLYING = (Motion.READY, Motion.MOVING, Motion.HOLD)

_UNSETTLED = ("link_lost", "leaving", "left", "starting", "standby", "landing")
"""Reported phases that keep a fault hold from ending by itself."""


class SwarmProtocol(Inputs):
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
        super().__init__(config, me, now=now, join=join)
        self._stopped = False

    def submit(
        self, sub: TargetSubmit, now: float, sender: str
    ) -> tuple[SubmitReply, list[Action]]:
        """A target submission from ground station ``sender`` (the coordinator's queryable);
        answers accepted or refused."""
        reply, actions = super().submit(sub, now, sender)
        if reply.accepted and reply.reason != "duplicate":
            actions += self.coordinate(now)
        return reply, self._loopback(actions, now)

    def computed(self, token: int, result: object, now: float) -> list[Action]:
        """A :class:`~agent.protocol.actions.Compute` job's result, with ``now`` read after it.

        ``result`` is what the job returned, or what it raised. A result no
        open round asks for (a stale or unknown token: the round ended, or the
        motion was planned again) is logged and ignored.
        """
        return self._loopback(self.coord_computed(token, result, now), now)

    # -- time ------------------------------------------------------------------------------

    def tick(self, now: float) -> list[Action]:
        """Advance time: timers, retransmissions, timeouts, the coordinator's work."""
        self.back(now)  # the recovery backing's release timer (also kept by state, coordinate)
        out = self._timers(now)
        out += self.leaving_tick(now) + self.joining_tick(now)
        out += self.sense(now)  # before the coordinator's covered reports of this tick
        if self.is_coordinator:
            out += self.coord_tick(now)
        if now - self._last_retransmit >= self.cfg.timing.retransmit_s:
            self._last_retransmit = now
            p = self.part
            if p is not None:
                req = p.runner.pending_request()
                if req is not None:
                    out.append(Send(req.dst, req))
                if p.runner.done is not None:
                    out.append(Publish(p.runner.done))  # until the decision: it decides on it
        self._sync_motion(now)
        return self._loopback(out, now)

    def _sync_motion(self, now: float) -> None:
        """READY while standing, MOVING while a leg runs."""
        running = now < self.leg.t_end and (
            self.leg.start != self.leg.dest or self.leg.before is not None or self.leg.blending
        )
        if self.st.motion is Motion.READY and running:
            self.st.apply(Input.PLAN_STARTED)
        elif self.st.motion is Motion.MOVING and not running:
            self.st.apply(Input.PLAN_ENDED)

    def _timers(self, now: float) -> list[Action]:
        tm = self.cfg.timing
        out: list[Action] = []
        if self._stopped:
            return out
        if (
            self.st.motion is Motion.STARTING
            and not self.launched
            and (self.cfg.autostart or self.joining)
            and self.autopilot_ready  # Flight.launch needs Flight.connect done
            and self.link_ok  # a gap before launch: launched once the link is back
            and now - self.created >= tm.startup_listen_s
        ):
            if self.clock_off is not None:
                return self.clock_refusal(now, "not launching")  # stays put; retried next tick
            self.launched = True
            self.st.apply(Input.LAUNCH)
            out.append(Launch())
        if self.link_lost_since is not None and now - self.link_lost_since > tm.autopilot_fail_s:
            out += self.leave(now, "autopilot")
        low = self.cfg.battery_leave > 0 and 0 <= self.battery <= self.cfg.battery_leave
        if low and self.st.motion in _FLYING:
            out += self.leave(now, "battery")
        if self.st.membership is Membership.MEMBER and self.st.motion in _FLYING:
            out += self._neighbour_silence(now)
            if self.st.motion is Motion.HOLD and self.st.cause is HoldCause.FAULT:
                out += self._fault_cleared(now)
        in_air = self.st.motion in _FLYING and self.st.membership is not Membership.LEFT
        if in_air and len(self.configured) > 1 and now - self.last_peer_heard > tm.alone_timeout_s:
            out += self._alone(now)
        if self.departed is not None:
            since, home = self.departed
            landed = not self.armed or not self.link_ok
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
        if self.formed_at is None:
            return []
        out: list[Action] = []
        timeout = self.cfg.timing.neighbor_timeout_s
        flying = (
            self.st.motion is Motion.MOVING or now < self.t_switch or self.committed.running(now)
        )
        for v in self.guarded_neighbors(now):
            last = max(self.heard.get(v, -math.inf), self.formed_at, self.applied_at)
            if now - last <= timeout:
                continue
            self.fault_at = now
            if not flying or now - self.silence_alarmed.get(v, -math.inf) < 1.0:
                continue
            self.silence_alarmed[v] = now
            out.append(Publish(Alarm(t=now, uav=self.me, kind="neighbour_silent", peer=v)))
            out += self.hold(now, f"no state from neighbour {v} for {now - last:.1f} s")
        return out

    def _fault_cleared(self, now: float) -> list[Action]:
        """A fault hold ends by itself once everyone is heard, settled, at rest and in range."""
        tm = self.cfg.timing
        if self.gone or not self.link_ok or now - self.fault_at < tm.fault_clear_s:
            return []
        if self.ahead():
            return []  # the swarm flies a later topology: its decision comes first
        for u in self.topo.ids:
            if u == self.me:
                continue
            st = self.states.get(u)
            heard = self.heard.get(u, -math.inf)
            if st is None or now - heard > self.stale_after_s(u, now) or not st.link_ok:
                return []
            if st.phase in _UNSETTLED:
                return []
            if math.hypot(st.vx, st.vy) > tm.rest_speed_m_s:
                return []  # still halting (see below)
        if math.hypot(*self.velocity) > tm.rest_speed_m_s:
            # the resumption plan starts everyone where they are, at rest: flown while the
            # swarm still halts, every autopilot stops dead and overshoots by v^2 / 2a
            return []
        return self.resume(now, auto=True)

    def _alone(self, now: float) -> list[Action]:
        """No peer heard for ``alone_timeout_s``: there is no swarm left to fly with; go home."""
        why = f"no peer heard for {self.cfg.timing.alone_timeout_s:g} s; returning to launch"
        out = self.event(now, "alone", why, "error")
        if self.st.membership is Membership.MEMBER:
            self.leave_reason = "alone"
            self.st.apply(Input.LEAVE)
        self.st.apply(Input.LEAVE_DONE)
        self.gone[self.me] = self.position
        return [*out, Depart(why, fly_home=True)]

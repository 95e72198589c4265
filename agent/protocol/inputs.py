"""The agent's inputs other than messages: the flight layer's reports, alarms, liveliness.

Each report is a typed call with the time; the thresholds that turn reports
into decisions (how long the setpoint mode may be lost, when a link loss is a
failure) are applied here or in :meth:`agent.protocol.SwarmProtocol.tick`,
never in the node. Once the vehicle is released to the operator
(:meth:`Inputs.taken_over`), nothing that commands it goes out any more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.messages import (
    Alarm,
    InView,
    State,
)
from agent.protocol.actions import Action, Depart, Hold, Publish, Release, Stop
from agent.protocol.backing import Backing
from agent.protocol.coordinator import Coordinator
from agent.protocol.inbox import Inbox
from agent.protocol.membership import LEAVE_REASONS, OwnMembership
from agent.protocol.states import Input, Membership, Motion
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from planner import coverage
from planner.blend import Halt

__all__ = ["Inputs"]


@dataclass(eq=False, repr=False)
class Inputs:
    """What the flight layer, the safety monitor and the liveliness tokens report."""

    view: SwarmView
    backing: Backing
    changes: TopologyChanges
    own: OwnMembership
    coord: Coordinator
    inbox: Inbox

    def __post_init__(self) -> None:
        self.in_view_sent: set[int] = set()  # open targets this UAV has reported in view
        self.battery = -1.0
        self.armed = True
        self.link_lost_since: float | None = None

    # -- peers --------------------------------------------------------------------------

    def peer_alive(self, uav: int, now: float) -> list[Action]:
        """A peer's liveliness token appeared."""
        if uav not in self.view.known:
            return self.view.event(
                now, "unknown_uav", f"liveliness from unknown UAV {uav}", "warning"
            )
        self.view.alive.add(uav)
        if uav in self.view.lost:
            self.view.lost[uav] = True  # its next state may bring it back (_member_back)
        return []

    def peer_lost(self, uav: int, now: float) -> list[Action]:
        """A peer's liveliness token vanished: a member failed; everyone holds, then recovers."""
        if uav not in self.view.alive or uav == self.view.me:
            return []
        self.view.alive.discard(uav)
        self.view.join_requests.pop(uav, None)  # a joiner that died asks no more
        self.view.leave_claims.pop(uav, None)
        last = self.view.states.pop(uav, None)
        self.view.heard.pop(uav, None)
        if uav in self.view.gone or uav not in self.view.topo:
            return []
        here = (last.x, last.y) if last is not None else self.view.committed.position(uav, now)
        out: list[Action] = []
        if self.view.member and uav in self.view.topology_at(now).neighbors(self.view.me):
            out.append(Publish(Alarm(t=now, uav=self.view.me, kind="neighbour_lost", peer=uav)))
        out += self.inbox.member_gone(uav, here, now, "lost")
        self.view.lost[uav] = False  # its token has gone, and not come back yet
        return self.inbox.loopback(out, now)

    # -- the flight layer's reports ---------------------------------------------------------

    def connected(self, now: float) -> list[Action]:
        """The autopilot is connected with a fix: standby, until ``takeoff`` or (``autostart``,
        joining) the end of the start-up listening (:meth:`.core.SwarmProtocol.tick`)."""
        if self.view.st.motion is not Motion.STARTING:
            return []
        self.view.st.apply(Input.CONNECTED)
        if self.view.cfg.autostart or self.view.joining:
            return []
        return self.view.event(now, "standby", f"UAV {self.view.me} connected; waiting for takeoff")

    def formed(self, now: float) -> list[Action]:
        """The UAV stands at its formation (or waiting) position: it takes part from now."""
        self.view.st.apply(Input.FORMED)
        self.view.formed_at = now
        return []

    def launch_failed(self, now: float, why: str) -> list[Action]:
        """Arming, take-off or the flight to the formation failed: the agent stops."""
        return self.inbox.loopback(
            [*self.view.event(now, "startup_failed", why, "error"), Stop(1, why)], now
        )

    def telemetry(
        self,
        x: float,
        y: float,
        now: float,
        vx: float = 0.0,
        vy: float = 0.0,
        *,
        battery: float = -1.0,
        armed: bool = True,
    ) -> None:
        """Own position (local metres), velocity (m/s, ENU), battery fraction, armed."""
        if math.isfinite(x) and math.isfinite(y):
            self.view.position = (x, y)
        self.view.velocity = (vx, vy) if math.isfinite(vx) and math.isfinite(vy) else (0.0, 0.0)
        self.battery = battery if math.isfinite(battery) else -1.0
        self.armed = armed

    def sense(self, now: float) -> list[Action]:
        """Open targets this UAV's telemetry has just put within sensing range: ``in_view``.

        Coverage as it happens (issue 15), besides the coordinator's
        phase-end ``covered``. Each target is reported at most once by this
        UAV, and only while it flies in the swarm on a live autopilot link
        (its position is then the autopilot's). The range is ``r_s`` plus
        ``arrival_tolerance_m``: the slack the ``covered`` report grants the
        covering UAV (``docs/interpretations.md``), so a covered target is
        never in view later than covered. A target forgotten here once it
        has a final status: memory stays bounded by the open targets.
        """
        flying = self.view.st.motion in (Motion.READY, Motion.MOVING, Motion.HOLD)
        if self.in_view_sent:
            self.in_view_sent = {t for t in self.in_view_sent if t not in self.view.final}
        if not flying or not self.view.link_ok or self.inbox.departed is not None:
            return []
        if self.view.st.membership is Membership.LEFT:
            return []
        reach = self.view.cfg.r_s + self.view.cfg.timing.arrival_tolerance_m
        x, y = self.view.position
        out: list[Action] = []
        for t in self.view.targets.values():
            if t.id in self.view.final or t.id in self.in_view_sent:
                continue
            if math.hypot(t.x - x, t.y - y) <= reach:
                self.in_view_sent.add(t.id)
                out.append(Publish(InView(target_id=t.id, uav=self.view.me, t=now, x=x, y=y)))
        return out

    def link_lost(self, now: float, silent_s: float = 0.0, why: str = "") -> list[Action]:
        """The autopilot link is gone, its last report ``silent_s`` ago: stop planning, tell all.

        ``autopilot_fail_s`` counts from that last report, not from when the gap was seen.
        On the ground before its launch the UAV is on no edge in flight: it tells the
        swarm (an event) and does not launch until the link is back, but raises no alarm
        (a swarm-wide hold for a grounded UAV's gap would stop everyone for nothing).
        """
        self.view.link_ok = False
        self.link_lost_since = now - max(0.0, silent_s)
        if not why:
            why = f"no position report for {silent_s:.1f} s" if silent_s > 0 else "no heartbeat"
        if self.view.st.before_launch:
            text = f"autopilot link lost ({why}) before launch; not launching until it is back"
            return self.view.event(now, "link_lost", text, "warning")
        if self.view.st.can(Input.LINK_LOST):
            self.view.st.apply(Input.LINK_LOST)
        out: list[Action] = [Publish(Alarm(t=now, uav=self.view.me, kind="link_lost"))]
        out += [Hold("autopilot link lost")]
        out += self.view.event(
            now, "link_lost", f"autopilot link lost ({why}); not planning", "error"
        )
        return self.inbox.loopback(out, now)

    def link_restored(self, now: float) -> list[Action]:
        """The autopilot answers again: hold (a fault hold), until the swarm resumes."""
        self.view.link_ok = True
        self.link_lost_since = None
        self.view.fault_at = now
        if self.view.st.motion is Motion.LINK_LOST:
            self.view.st.apply(Input.LINK_RESTORED)
        text = "autopilot link restored" + ("" if self.view.st.before_launch else "; holding")
        return self.view.event(now, "link_restored", text)

    def autopilot_link(
        self, now: float, silent_s: float, heartbeat: bool, heard: bool = True
    ) -> list[Action]:
        """The link's report, every tick: ``silent_s`` without a position report (as far as
        the reader has looked), ``heartbeat`` while heartbeats come, ``heard`` once any came.

        Lost past ``[mavlink] position_silence_s`` of silence or without heartbeats
        (:meth:`link_lost`), restored once both are back (:meth:`link_restored`); before
        the first heartbeat there is no link to lose (start-up waits for it).
        """
        if not heard:
            return []
        ok = heartbeat and silent_s <= self.view.cfg.link.position_silence_s
        if ok == self.view.link_ok:
            return []
        if ok:
            return self.link_restored(now)
        why = "" if heartbeat else "no heartbeat"
        return self.link_lost(now, silent_s, why)

    def clock(self, now: float, ok: bool, why: str) -> list[Action]:
        """The agent's clock against the autopilot's GPS time (``[mavlink] clock_limit_s``).

        While it is off, the UAV neither launches nor flies a decision (it is
        refused like a bad plan): the common start and arrival assume one clock.
        """
        if ok:
            was, self.view.clock_off = self.view.clock_off, None
            if was is None:
                return []
            self.view.clock_said = -math.inf
            return self.view.event(now, "clock_ok", f"UAV {self.view.me}: {why}")
        self.view.clock_off = why
        return []

    def taken_over(self, now: float, reason: str, detail: str = "") -> list[Action]:
        """The operator or a failsafe has the vehicle: leave the swarm, command nothing more.

        ``reason`` is the flight layer's (:class:`agent.takeover.TakeoverWatch`:
        ``operator``, ``failsafe``, ``battery``, ``disarmed``, ``altitude_loss``,
        ``autopilot``); the leave carries it. Launched, the vehicle no longer flies the
        swarm's plan, so an ``alarm`` ``taken_over`` holds everyone first, before its
        ``leaving`` state reaches them (the leave's recovery then starts from rest); on
        the ground it is on no edge.
        """
        if self.view.st.motion is Motion.RELEASED:
            return []
        launched = not self.view.st.before_launch
        self.view.st.apply(Input.RELEASE)
        out: list[Action] = [Release(reason)]
        if launched and self.view.st.membership is Membership.MEMBER:
            out.append(Publish(Alarm(t=now, uav=self.view.me, kind="taken_over")))
        text = f"UAV {self.view.me} taken over ({reason}{': ' + detail if detail else ''})"
        out += self.view.event(now, "taken_over", text[:300], "warning")
        if self.view.st.membership is Membership.MEMBER:
            out += self.own.leave(now, reason if reason in LEAVE_REASONS else "operator")
        elif self.view.st.membership is Membership.JOINING:
            self.view.st.apply(Input.LEAVE_DONE)
            out.append(Depart(f"taken over ({reason})", fly_home=False))
        return self.inbox.loopback(out, now)

    def edge_alarm(self, peer: int, length: float, now: float) -> list[Action]:
        """The safety monitor saw an edge past the guard band: alarm the swarm and hold."""
        size = length if math.isfinite(length) and length < 1e9 else 1e9
        alarm = Alarm(t=now, uav=self.view.me, kind="edge", peer=peer, length=size)
        held = self.coord.hold(now, f"edge ({self.view.me}, {peer}) is {size:.1f} m")
        return self.inbox.loopback([Publish(alarm), *held], now)

    # -- this UAV's state message -------------------------------------------------------------

    def state(
        self,
        now: float,
        *,
        mode: str = "",
        armed: bool = False,
        battery: float = -1.0,
        alt: float = 0.0,
        vx: float = 0.0,
        vy: float = 0.0,
        clock_offset_s: float | None = None,
    ) -> State:
        """This UAV's state message; the flight layer adds mode, armed, battery, altitude, speed
        and the clock's offset from the autopilot's GPS time."""
        self.backing.back(now)
        dest = self.view.committed.dests.get(self.view.me, self.view.join_aim or self.view.leg.dest)
        cov = coverage(
            {self.view.me: self.view.position}, self.view.target_points(), self.view.cfg.r_s
        )[self.view.me]
        msg = State(
            uav=self.view.me,
            t=now,
            phase=self.view.phase.value,
            x=self.view.position[0],
            y=self.view.position[1],
            dest_x=dest[0],
            dest_y=dest[1],
            epoch=self.view.committed.r,
            version=self.view.version,
            covered=sorted(cov),
            link_ok=self.view.link_ok,
            clock_offset_s=clock_offset_s,
            coordinator=self.view.is_coordinator,
            backs=self.backing.backs,
            mode=mode,
            armed=armed,
            battery=battery,
            alt=alt,
            vx=vx,
            vy=vy,
            halt_t=self.halt_t,
        )
        self.view.own_states.append(now)
        return msg

    @property
    def halt_t(self) -> float | None:
        """When this UAV's leg began halting a blended motion (a hold), else None."""
        m = self.view.leg.motion
        return m.t_brake if isinstance(m, Halt) else None

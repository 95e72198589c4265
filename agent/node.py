"""One agent process: the loop that shuttles values between Zenoh, MAVLink and the protocol.

Every ``1 / setpoint_hz`` seconds the loop drains the Zenoh queue into the
protocol, reports the autopilot (position, velocity, battery, link health,
setpoint mode or take-over) as typed inputs, runs the safety monitor, ticks
the protocol, carries out its actions and publishes the state when due.
Nothing here decides anything — every timer and threshold that does lives in
:mod:`agent.protocol` — and nothing from outside ends the loop: every input is
handled under a guard that logs the error, publishes an event and drops the
input, so the agent keeps flying.

The protocol's expensive planning (:class:`~agent.protocol.Compute`: the
coordinator's motion into a new plan) runs in a worker process
(:class:`~agent.planning.Planner`), so that the loop goes on ticking, watching
the edges and publishing the state meanwhile, without waiting for the GIL;
its result comes back through the inbox and into the protocol with the clock
read when the loop takes it.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from typing import Any, Literal, Protocol

from agent.config import SwarmConfig, signing_key
from agent.errors import ConfigError, LinkError, LocalProtocolError, RemoteProtocolError
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink, open_link
from agent.messages import Bounds, Event, SubmitReply
from agent.planning import Planner
from agent.protocol import (
    Action,
    Compute,
    Depart,
    Fly,
    Hold,
    Land,
    Launch,
    Leg,
    Log,
    Motion,
    Publish,
    Release,
    Send,
    Stop,
    SwarmProtocol,
)
from agent.pump import Pump
from agent.safety import SafetyMonitor
from agent.state_push import StatePush
from agent.zenoh_bus import ZenohBus
from planner.errors import InfeasibleError

__all__ = ["Jobs", "Node"]

log = logging.getLogger("tpmp.agent")

ROUTES_PERIOD_S = 5.0
"""How often the routing table is republished."""

_WATCHED = (Motion.READY, Motion.MOVING, Motion.HOLD)
"""Motions in which the safety monitor watches the edges."""


def watched_plans(proto: SwarmProtocol, neighbors: Iterable[int], now: float) -> dict[int, Leg]:
    """Each watched neighbour's leg of the committed motion, where either end blends at ``now``.

    Every agent holds the whole swarm's committed motion (a decision carries
    it, the running blend included), so the safety monitor can bound an edge
    by both ends' planned halts (:meth:`agent.safety.SafetyMonitor.on_plan`).
    Only blended motions are passed (either end's leg blending or halting a
    blend now, the plan flown until the committed one departs included); on
    straight legs the straight-line model with the profile's lead is exact
    enough. A neighbour the motion does not name is judged by its velocity
    alone. A neighbour whose latest state says it halts this plan's blend
    (``State.halt_t``, same ``epoch``) is given that halt, the one it flies
    (the monitor still measures its report against it).
    """
    c = proto.view.committed
    out: dict[int, Leg] = {}
    for n in neighbors:
        if n in c.dests and n in c.starts and (c.blend is None or n in c.blend.ids):
            try:
                leg = c.leg(n)
            except (KeyError, InfeasibleError):  # (a replaced plan that did not name it)
                continue
            st = proto.view.states.get(n)
            halt_t = st.halt_t if st is not None and st.epoch == c.r else None
            if halt_t is not None and leg.blending_at(halt_t):
                leg = leg.braked(halt_t)  # (a halt of this plan's blend, not of one before it)
            if leg.blending_at(now) or proto.view.leg.blending_at(now):
                out[n] = leg
    return out


class Jobs(Protocol):
    """What runs planning jobs: a :class:`~agent.planning.Planner` (a worker process), or,
    in tests that plan closures, a thread pool."""

    def submit(self, fn: Callable[[], Any], /) -> Future[Any]: ...


class Node:
    """Runs one agent until :meth:`stop` (or the protocol's :class:`~agent.protocol.Stop`)."""

    def __init__(
        self,
        cfg: SwarmConfig,
        me: int,
        *,
        join: bool = False,
        clock: Callable[[], float] = time.time,
        pump: Pump | None = None,
        setpoints: Pump | None = None,
        planner: Jobs | None = None,
    ) -> None:
        self.cfg = cfg
        self.pump = pump
        """The MAVLink pump a host shares between its agents (None: the link's own)."""
        self.setpoints = setpoints
        """The pump that streams a host's setpoints (None: the link's pump)."""
        self.me = me
        self.join = join
        self.clock = clock
        self.uav = cfg.uav(me)
        self._stop = threading.Event()
        self._bounds = Bounds.from_config(cfg)
        self._own_planner = planner is None
        self._planner: Jobs = planner if planner is not None else Planner(f"planner of UAV {me}")
        """What runs the protocol's planning jobs, off the loop: a host's shared
        :class:`~agent.planning.Planner`, or the agent's own."""
        self._inbox: queue.SimpleQueue[tuple[Any, ...]] | None = None

    def stop(self) -> None:
        """Ask the loop to finish."""
        self._stop.set()

    def run(self) -> int:
        """Run the agent; returns an exit status."""
        cfg = self.cfg
        try:
            key = signing_key(cfg, self.me)  # this UAV's own key, else the swarm's
        except ConfigError as e:
            log.error("%s", e)
            return 2
        inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        try:
            bus = ZenohBus(cfg, self.me, inbox)
        except LinkError as e:
            log.error("%s", e)
            return 1
        try:
            link = open_link(cfg, self.me, signing_key=key, pump=self.pump)
        except LinkError as e:
            log.error("%s", e)
            bus.close()
            return 1
        flight = Flight(
            self.cfg, self.me, link, clock=self.clock, join=self.join, pump=self.setpoints
        )
        if isinstance(self._planner, Planner):
            self._planner.warm()  # (the worker starts while the autopilot connects; never raises)
        try:
            return self._loop(bus, link, flight)
        finally:
            if self._own_planner and isinstance(self._planner, Planner):
                self._planner.close()
            flight.close()
            link.close()
            bus.close()

    # -- the loop ---------------------------------------------------------------------------

    def _loop(self, bus: ZenohBus, link: MavlinkLink, flight: Flight) -> int:
        cfg = self.cfg
        proto = SwarmProtocol(cfg, self.me, now=self.clock(), join=self.join)
        safety = SafetyMonitor(
            r_c=cfg.r_c,
            guard_m=cfg.guard_m,
            a_max=cfg.a_max,
            period_s=1.0 / cfg.timing.setpoint_hz,
            v_max=cfg.v_max,
        )
        self._push = StatePush(bus.publish_soon)  # a state per position report while flying
        self._inbox = bus.inbox  # planning results come back through it
        link.add_listener(lambda msg, _t: self._on_report(msg, flight, link))
        threading.Thread(target=flight.connect, name="connect", daemon=True).start()
        period = 1.0 / cfg.timing.setpoint_hz
        next_tick = next_state = next_summary = next_routes = self.clock()
        self._fence_told = False
        self._fix_t = math.inf  # when the position fed to the protocol was reported
        routes_key: tuple[int, bool] | None = None
        while not self._stop.is_set():
            # Messages are handled the moment they arrive; the periodic work runs every period.
            try:
                item = bus.inbox.get(timeout=max(0.0, next_tick - self.clock()))
            except queue.Empty:
                item = None
            if item is not None:
                now = self.clock()
                code = self._execute(self._handle(proto, item, now), bus, flight, now)
                if code is not None:
                    return code
                if self.clock() < next_tick:
                    continue
            now = self.clock()
            next_tick = max(next_tick + period, now)
            actions: list[Action] = []
            for st in bus.take_states():
                actions += self._handle(proto, ("msg", st), now)
            actions += self._guard(now, "autopilot", self._report, proto, flight, link, now)
            actions += self._guard(now, "safety", self._watch, proto, flight, safety, now)
            actions += self._guard(now, "tick", proto.tick, now)
            code = self._execute(actions, bus, flight, now)
            if code is not None:
                return code
            self._guard(now, "bus", self._serve, bus, proto, now)
            if self._push.armed is not None and not self._pushing(proto, now):
                next_state = now  # its states stop or change: the loop's state now
            if now >= next_state:
                next_state = now + cfg.timing.state_period_s
                summary = now >= next_summary  # this one to everyone, the others to followers
                if summary:
                    next_summary = now + cfg.timing.summary_period_s
                self._guard(now, "state", self._publish_state, bus, proto, link, now, summary)
            key = (proto.view.version, proto.topology_at(now) is proto.view.topo)
            if now >= next_routes or key != routes_key:
                next_routes, routes_key = now + ROUTES_PERIOD_S, key
                self._guard(now, "routes", self._publish_routes, bus, proto, now)
        return 0

    def _guard(
        self, now: float, what: str, f: Callable[..., list[Action] | None], *args: Any
    ) -> list[Action]:
        """Run ``f(*args)``; whatever it raises is logged and published, and the agent goes on."""
        level: Literal["warning", "error"] = "error"
        try:
            return f(*args) or []
        except RemoteProtocolError as e:
            log.warning("refused (%s): %s", what, e)
            code, level, text = "refused", "warning", str(e)
        except LocalProtocolError as e:
            log.error("protocol error (%s): %s", what, e)
            code, text = "protocol_error", f"{what}: {e}"
        except LinkError as e:
            log.error("autopilot (%s): %s", what, e)
            code, text = "link_error", f"{what}: {e}"
        except Exception as e:  # nothing from outside may end the agent
            log.exception("internal error (%s)", what)
            code, text = "internal_error", f"{what}: {type(e).__name__}: {e}"
        ev = Event(t=now, code=code, text=text[:500], uav=self.me, level=level)
        return [Publish(ev)]

    def _handle(self, proto: SwarmProtocol, item: tuple[Any, ...], now: float) -> list[Action]:
        kind = item[0]
        if kind == "msg":
            sender = item[2] if len(item) > 2 else None

            def receive() -> list[Action]:
                self._bounds.check(item[1])  # implausible values never reach the protocol
                return proto.receive(item[1], now, sender)

            return self._guard(now, "message", receive)
        if kind == "alive":
            return self._guard(now, "liveliness", proto.peer_alive, item[1], now)
        if kind == "lost":
            return self._guard(now, "liveliness", proto.peer_lost, item[1], now)
        if kind == "submit":

            def submit() -> list[Action]:
                try:
                    self._bounds.check(item[1])
                except RemoteProtocolError as e:
                    item[2](SubmitReply(accepted=False, reason=str(e)))
                    raise
                reply, actions = proto.submit(item[1], now, item[3])  # the key's sender
                item[2](reply)
                return actions

            return self._guard(now, "submission", submit)
        if kind == "computed":  # a planning job's result, at the clock read as it is taken
            done: Future[object] = item[2]

            def computed() -> list[Action]:
                err = done.exception()  # (a cancelled job raises here: logged, not fatal)
                return proto.computed(item[1], err if err is not None else done.result(), now)

            return self._guard(now, "planning", computed)
        if kind == "bad":
            return self._guard(now, "bus", _raise, RemoteProtocolError(str(item[1])))
        return []

    def _report(
        self, proto: SwarmProtocol, flight: Flight, link: MavlinkLink, now: float
    ) -> list[Action]:
        """The autopilot's reports, as the protocol's typed inputs."""
        out: list[Action] = []
        tel = link.telemetry
        motion = proto.view.st.motion
        if motion is Motion.LAUNCHING and flight.failed is not None:
            return proto.launch_failed(now, flight.failed)
        if motion is Motion.STARTING and flight.connected.is_set():
            out += proto.connected(now)
        if motion is Motion.LAUNCHING and flight.ready.is_set():
            out += proto.formed(now)
            log.info("UAV %d in formation, ready", self.me)
        fix = flight.fix()  # position and velocity of one report, and when it came
        if fix is not None:
            (x, y), (ve, vn), self._fix_t = fix
            proto.telemetry(x, y, now, ve, vn, battery=tel.battery, armed=tel.armed)
        out += proto.clock(now, *flight.clock_ok())
        was_ok = proto.view.link_ok
        out += proto.autopilot_link(
            now, link.position_silence(), link.alive(), heard=tel.heartbeat_t > 0
        )
        if was_ok and not proto.view.link_ok:
            log.warning("UAV %d: link lost with the reader %s", self.me, link.reader_status())
        if flight.fence.startswith("refused") and not self._fence_told:
            self._fence_told = True  # a refused geofence is reported, never fatal
            out += proto.event(now, "fence", f"UAV {self.me}: geofence {flight.fence}", "warning")
        out += self._stream_fault(proto, flight, now)
        reason = flight.taken_over()  # the operator or a failsafe has the vehicle
        if reason:
            detail = flight.watch.detail if flight.watch is not None else reason
            out += proto.taken_over(now, reason, detail)
        return out

    def _stream_fault(self, proto: SwarmProtocol, flight: Flight, now: float) -> list[Action]:
        """The setpoint stream fell back to holding since the last look: an event (the
        pump itself can only log; the ground station must hear of it)."""
        fault = flight.stream_fault()
        if fault is None:
            return []
        why, n = fault
        more = f" ({n} failures)" if n > 1 else ""
        text = f"UAV {self.me}: setpoint failed ({why[:200]}){more}; holding where it is"
        return proto.event(now, "setpoint_failed", text, "error")

    def _watch(
        self, proto: SwarmProtocol, flight: Flight, safety: SafetyMonitor, now: float
    ) -> list[Action]:
        """The safety monitor on the edges in force; its alarms go to the protocol."""
        fix = flight.fix()
        if fix is None or proto.view.st.motion not in _WATCHED:
            return []
        here, own_v, own_t = fix
        lead, left = proto.view.leg.lead(now) or (None, None)
        neighbors = list(proto.guarded_neighbors(now))
        states = proto.view.states  # the monitor judges the neighbours' reports only
        reports = {
            u: ((s.x, s.y), s.t, (s.vx, s.vy))
            for u in neighbors
            if (s := states.get(u)) is not None
        }
        out: list[Action] = []
        for peer, length in safety.check(
            here,
            reports,
            now,
            neighbors,
            own_velocity=own_v,
            profile_speed_m_s=lead,
            profile_left_m=left,
            own_plan=proto.view.leg,
            plans=watched_plans(proto, neighbors, now),
            own_t=own_t,
        ):
            log.warning("UAV %d: edge to %d alarms: %s", self.me, peer, safety.why.get(peer, ""))
            out += proto.edge_alarm(peer, length, now)
        return out

    def _serve(self, bus: ZenohBus, proto: SwarmProtocol, now: float) -> None:
        bus.serve_submissions(proto.view.is_coordinator)
        bus.follow(proto.full_rate_peers(now))  # subscriptions follow the topology in force

    @staticmethod
    def _fresh_states(proto: SwarmProtocol, now: float) -> bool:
        """Whether the neighbours get a state per position report: while this UAV or the
        swarm's plan moves, and while a hold halts it (up to 14 s on a blend, over which
        the neighbours' monitors judge edges that still change by the reports' age)."""
        m = proto.view.st.motion
        return m is Motion.MOVING or (
            m in (Motion.READY, Motion.HOLD)
            and (proto.view.committed.running(now) or now < proto.view.leg.t_end)
        )

    def _pushing(self, proto: SwarmProtocol, now: float) -> bool:
        """Whether the armed template still describes the protocol (the swarm flies the same
        plan and topology); else the loop publishes and re-arms now."""
        tpl = self._push.armed
        return (
            tpl is not None
            and self._fresh_states(proto, now)
            and (tpl.phase, tpl.epoch, tpl.version, tpl.coordinator)
            == (
                proto.view.phase.value,
                proto.view.committed.r,
                proto.view.version,
                proto.view.is_coordinator,
            )
        )

    def _on_report(self, msg: Any, flight: Flight, link: MavlinkLink) -> None:
        """On the MAVLink pump's thread: a position report goes to the neighbours at once."""
        if msg.get_type() != "GLOBAL_POSITION_INT" or self._push.armed is None:
            return
        fix = flight.fix()
        if fix is not None:
            (x, y), (ve, vn), t = fix
            self._push.on_fix(x, y, ve, vn, link.telemetry.alt_rel, t)

    def _publish_state(
        self,
        bus: ZenohBus,
        proto: SwarmProtocol,
        link: MavlinkLink,
        now: float,
        summary: bool,
    ) -> None:
        """The loop's state: the summary to everyone when due, else to the followers unless the
        reports' pushes (:class:`~agent.state_push.StatePush`, armed here while flying) are
        fresher than a state period."""
        t = link.telemetry
        mode = link.flavour.mode_name(t.custom_mode) if link.flavour else ""
        # stamped when its position came from the autopilot (what a neighbour compares with
        # its plan of us), carrying that report's velocity
        state = proto.state(
            min(now, self._fix_t),
            mode=mode,
            armed=t.armed,
            battery=t.battery if math.isfinite(t.battery) else -1.0,
            alt=t.alt_rel if math.isfinite(t.alt_rel) else 0.0,
            vx=proto.view.velocity[0],
            vy=proto.view.velocity[1],
            clock_offset_s=link.clock_offset_s,
        )
        moving = self._fresh_states(proto, now)
        self._push.arm(state if moving else None)
        fresh = self._push.pushed_at >= state.t - self.cfg.timing.state_period_s
        if summary or not (moving and fresh):
            bus.publish(state, summary=summary)

    def _publish_routes(self, bus: ZenohBus, proto: SwarmProtocol, now: float) -> None:
        bus.publish(proto.routes(now))

    # -- actions ------------------------------------------------------------------------------

    def _execute(
        self, actions: list[Action], bus: ZenohBus, flight: Flight, now: float
    ) -> int | None:
        """Carry out the protocol's actions; an exit status once it asks to stop."""
        code: int | None = None
        for a in actions:
            try:
                done = self._do(a, bus, flight)
                code = done if code is None else code
            except Exception:  # a failed put or command must not end the agent
                log.exception("UAV %d: %s failed", self.me, type(a).__name__)
        return code

    def _do(self, a: Action, bus: ZenohBus, flight: Flight) -> int | None:
        if isinstance(a, Publish):
            bus.publish(a.msg)
        elif isinstance(a, Send):
            bus.send(a.uav, a.msg)
        elif isinstance(a, Fly):
            flight.fly(a.leg)
        elif isinstance(a, Hold):
            flight.hold()  # the protocol's event already logged why
        elif isinstance(a, Land):
            log.warning("UAV %d: %s", self.me, a.reason)
            (flight.return_home if a.home else flight.land)()
        elif isinstance(a, Launch):
            threading.Thread(target=flight.launch, name="launch", daemon=True).start()
        elif isinstance(a, Release):
            log.warning("UAV %d: released to the %s; no more setpoints", self.me, a.reason)
            flight.release()
        elif isinstance(a, Depart):
            log.warning("UAV %d: %s", self.me, a.reason)
            if a.fly_home:
                flight.return_home()
        elif isinstance(a, Stop):
            log.warning("UAV %d: %s; agent stops", self.me, a.reason)
            return a.code
        elif isinstance(a, Log):
            getattr(log, a.level, log.info)(a.text)
        elif isinstance(a, Compute):
            self._compute(a)
        return None

    def _compute(self, a: Compute) -> None:
        """Run a planning job on the worker; its result goes to the inbox, to the loop."""
        inbox = self._inbox
        assert inbox is not None, "the loop runs"
        token = a.token
        self._planner.submit(a.job).add_done_callback(lambda f: inbox.put(("computed", token, f)))


def _raise(e: Exception) -> list[Action]:
    raise e

"""N protocol objects on an in-memory bus: seeded drops, delays, reordering, fake time."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from agent.config import SwarmConfig, parse
from agent.errors import RemoteProtocolError
from agent.messages import Command, Decision, Event, Message, decode, encode
from agent.protocol import (
    Compute,
    Depart,
    Fly,
    Hold,
    Land,
    Launch,
    Leg,
    Membership,
    Publish,
    Release,
    Send,
    Snapshot,
    Stop,
    SwarmProtocol,
)
from planner import Point, Topology


def born(cfg: SwarmConfig, now: float) -> float:
    """When to start an agent that ``into_formation`` brings up at ``now``: with ``autostart``,
    its start-up listening (``startup_listen_s``) already over."""
    return now - (cfg.timing.startup_listen_s if cfg.autostart else 0.0)


def into_formation(p: SwarmProtocol, now: float, cfg: SwarmConfig) -> None:
    """Bring a new agent into formation through its real inputs: the autopilot connected
    (standby), the launch (the ground station's takeoff; by itself with ``autostart`` or
    joining, once it has listened since ``now - startup_listen_s``), in formation."""
    p.connected(now)
    s = p.snapshot()
    if cfg.autostart or s.membership is Membership.JOINING:
        out = p.tick(now)
    else:
        takeoff = Command(cmd="takeoff", uav=s.me, t=now, nonce=f"takeoff-{s.me}")
        out = p.receive(takeoff, now)
    assert any(isinstance(a, Launch) for a in out), f"UAV {s.me} did not launch: {out}"
    p.formed(now)


def swarm_config(
    topo: Topology,
    pos: dict[int, Point],
    *,
    margin: float = 0.0,
    zenoh_base: int = 17450,
    reserves: dict[int, Point] | None = None,
    zenoh: dict[str, Any] | None = None,
    **swarm: Any,
) -> SwarmConfig:
    """A swarm configuration around a planner topology (ports are never opened here).

    ``zenoh``: the ``[zenoh]`` section (default: plain TCP, ``insecure = true``).
    """
    spare = reserves or {}
    everyone = {**{u: pos[u] for u in topo.ids}, **spare}
    data = {
        "swarm": {
            "name": "test",
            "origin": {"lat": 47.0, "lon": 8.0, "alt": 400.0},
            "altitude_m": 20.0,
            "r_c": 70.0,
            "r_s": 50.0,
            "v_max": 20.0,
            "margin_m": margin,
            "area": [[-5000, -5000], [5000, -5000], [5000, 5000], [-5000, 5000]],
            "edges": [list(e) for e in topo.edges],
        }
        | swarm,
        "zenoh": zenoh if zenoh is not None else {"insecure": True},
        "uav": [
            {
                "id": u,
                "sysid": i + 1,
                "mavlink": f"udpin:127.0.0.1:{14540 + i}",
                "x": p[0],
                "y": p[1],
                "zenoh_listen": f"{'tcp' if zenoh is None else 'tls'}/127.0.0.1:{zenoh_base + i}",
                "reserve": u in spare,
            }
            for i, (u, p) in enumerate(everyone.items())
        ],
    }
    return parse(data)


def _run(job: Callable[[], object]) -> object:
    """A planning job's result, or what it raised (as the node feeds it back)."""
    try:
        return job()
    except Exception as e:
        return e


class Harness:
    """Deliver every agent's messages to the others, in a seeded random order.

    Each message is encoded and decoded on the way (so the wire schema is
    exercised), delayed by a random latency, and dropped with probability
    ``drop``. Time advances in steps of ``dt``; every agent ticks each step and
    publishes its state every ten steps. With ``fly``, every UAV is an ideal
    airframe: it is where its leg's setpoint puts it, and reports that.
    Reserve UAVs of the configuration are not started: :meth:`start_joiner`.
    Every message is delivered with its sender's id (as the Zenoh key will
    say); :meth:`inject` puts a message from anyone, a stranger included.
    A planning job (:class:`~agent.protocol.Compute`) runs inline and its
    result goes back at once; with ``plan_s`` it goes back that much later
    (planning "takes" that long while everyone goes on), with that later
    clock, or with the clock of the call that asked (``stale_plans``: the
    way decisions were timed before issue 15's fix, sent late).
    """

    def __init__(
        self,
        cfg: SwarmConfig,
        seed: int,
        *,
        drop: float = 0.0,
        latency: tuple[float, float] = (0.0005, 0.005),
        dt: float = 0.01,
        check: Callable[[Harness], None] | None = None,
        fly: bool = False,
        plan_s: float = 0.0,
        stale_plans: bool = False,
        start: float = 1000.0,
    ) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.drop = drop
        self.latency = latency
        self.dt = dt
        self.now = start  # (a real agent's clock is the epoch's: 1.7e9 s)
        self.fly = fly
        self.plan_s = plan_s
        self.stale_plans = stale_plans
        self.plans: list[tuple[float, int, int, object, float]] = []
        """Planning results not yet back: (due, UAV, token, result, asked at)."""
        self.computed: list[tuple[int, int, float, float]] = []
        """Every result fed back: (UAV, token, asked at, fed at)."""
        self.protos = {
            u.id: SwarmProtocol(cfg, u.id, now=born(cfg, self.now))
            for u in cfg.uavs
            if not u.reserve
        }
        self.legs: dict[int, Leg] = {u: p.snapshot().leg for u, p in self.protos.items()}
        self.departed: dict[int, Depart] = {}
        self.stopped: dict[int, Stop] = {}
        self.landed: dict[int, Land] = {}
        self.released: dict[int, Release] = {}
        self.queue: list[tuple[float, int, int, bytes, int | str | None]] = []
        self.steps = 0
        self._n = itertools.count()
        self.decisions: list[Decision] = []
        self.flown: dict[int, list[Fly]] = {u.id: [] for u in cfg.uavs}
        self.holds: dict[int, list[Hold]] = {u.id: [] for u in cfg.uavs}
        self.published: list[Message] = []
        self.check = check
        self.silent: set[int] = set()
        self.battery: dict[int, float] = {}
        """Battery fractions the ideal airframes report (``fly``); unknown (-1) if unset."""
        self.velocity: dict[int, Point] = {}
        """The velocity each UAV's telemetry last reported (at rest until it flies)."""
        self.drop_if: Callable[[int, Message], bool] = lambda dst, msg: False
        for u, p in self.protos.items():
            for q in self.protos:
                self.handle(u, p.peer_alive(q, self.now))
            into_formation(p, self.now, cfg)
        self.broadcast_states()

    def handle(self, src: int, actions: list) -> None:
        """Carry out one agent's actions: messages onto the bus, flight onto its airframe."""
        if src in self.silent:
            return
        for a in actions:
            if isinstance(a, Publish):
                self.published.append(a.msg)
                is_new = isinstance(a.msg, Decision) and all(d.r != a.msg.r for d in self.decisions)
                if is_new and src == self.coordinator:  # repeats are not new decisions
                    self.decisions.append(a.msg)
                payload = encode(a.msg)  # once, as the bus puts it once for every subscriber
                for dst in self.protos:
                    if dst != src:
                        self._enqueue(dst, a.msg, src, payload)
            elif isinstance(a, Send):
                self._enqueue(a.uav, a.msg, src)
            elif isinstance(a, Fly):
                self.flown[src].append(a)
                self.legs[src] = a.leg
            elif isinstance(a, Hold):
                self.holds[src].append(a)
                self.legs[src] = self.legs[src].braked(self.now)
            elif isinstance(a, Depart):
                self.departed[src] = a
            elif isinstance(a, Stop):
                self.stopped[src] = a
            elif isinstance(a, Land):
                self.landed[src] = a
                self.legs[src] = self.legs[src].braked(self.now)
            elif isinstance(a, Release):
                self.released[src] = a
            elif isinstance(a, Compute):
                result = _run(a.job)
                if self.plan_s > 0:
                    self.plans.append((self.now + self.plan_s, src, a.token, result, self.now))
                else:
                    self._feed(src, a.token, result, self.now)

    def _feed(self, src: int, token: int, result: object, asked: float) -> None:
        """A planning result back into its agent, with the clock it is fed at (or asked at)."""
        self.computed.append((src, token, asked, self.now))
        now = asked if self.stale_plans else self.now
        self.handle(src, self.protos[src].computed(token, result, now))

    def _enqueue(
        self, dst: int, msg: Message, sender: int | str | None, payload: bytes | None = None
    ) -> None:
        if dst in self.silent or self.drop_if(dst, msg) or self.rng.random() < self.drop:
            return
        at = self.now + self.rng.uniform(*self.latency)
        data = encode(msg) if payload is None else payload
        heapq.heappush(self.queue, (at, next(self._n), dst, data, sender))

    def inject(
        self, msg: Message, sender: int | str | None = None, to: list[int] | None = None
    ) -> None:
        """Put ``msg`` on the bus as ``sender`` (None: unknown), for every agent or ``to``."""
        for dst in to if to is not None else list(self.protos):
            self._enqueue(dst, msg, sender)

    @property
    def coordinator(self) -> int:
        """The live agent that coordinates (the lowest id before anyone is lost)."""
        live = [u for u in sorted(self.protos) if u not in self.silent]
        return next((u for u in live if self.protos[u].snapshot().is_coordinator), live[0])

    def position(self, uav: int) -> Point:
        """Where an ideal airframe is now: on its leg's setpoint."""
        return self.legs[uav].setpoint(self.now)[0]

    def kill(self, uav: int) -> None:
        """The UAV's agent dies: it falls silent and its liveliness token drops everywhere."""
        self.silent.add(uav)
        for v, p in self.protos.items():
            if v not in self.silent:
                self.handle(v, p.peer_lost(uav, self.now))

    def start_joiner(self, uav: int) -> SwarmProtocol:
        """Start a reserve UAV's agent with ``--join``, in the air at its waiting point."""
        listened = self.now - self.cfg.timing.startup_listen_s
        p = SwarmProtocol(self.cfg, uav, now=listened, join=True)
        self.protos[uav] = p
        self.legs[uav] = p.snapshot().leg
        for v, q in self.protos.items():
            if v not in self.silent:
                self.handle(v, q.peer_alive(uav, self.now))
                self.handle(uav, p.peer_alive(v, self.now))
        into_formation(p, self.now, self.cfg)
        return p

    def snap(self, uav: int) -> Snapshot:
        """UAV ``uav``'s protocol state, frozen (what tests read)."""
        return self.protos[uav].snapshot()

    def snaps(self) -> dict[int, Snapshot]:
        """Every agent's protocol state, frozen, by id."""
        return {u: p.snapshot() for u, p in self.protos.items()}

    def broadcast_states(self) -> None:
        for u, p in self.protos.items():
            vx, vy = self.velocity.get(u, (0.0, 0.0))  # as the node reports its own telemetry
            self.handle(u, [Publish(p.state(self.now, vx=vx, vy=vy))])

    def step(self) -> None:
        self.now += self.dt
        # deliver in random order among those due (reordering)
        due = []
        while self.queue and self.queue[0][0] <= self.now:
            due.append(heapq.heappop(self.queue))
        self.rng.shuffle(due)
        for _, _, dst, payload, sender in due:
            self.handle(dst, self.deliver(dst, decode(payload), sender))
        ready = [p for p in self.plans if p[0] <= self.now]
        self.plans = [p for p in self.plans if p[0] > self.now]
        for _, src, token, result, asked in ready:
            self._feed(src, token, result, asked)
        if self.fly:
            for u, p in self.protos.items():
                (x, y), (vx, vy) = self.legs[u].setpoint(self.now)
                p.telemetry(x, y, self.now, vx, vy, battery=self.battery.get(u, -1.0))
                self.velocity[u] = (vx, vy)
        for u, p in list(self.protos.items()):
            self.handle(u, p.tick(self.now))
        self.steps += 1
        if self.steps % 10 == 0:
            self.broadcast_states()
        if self.check is not None:
            self.check(self)

    def deliver(self, dst: int, msg: Message, sender: int | str | None) -> list:
        """One message into one agent; a refusal (RemoteProtocolError) becomes an event."""
        try:
            return self.protos[dst].receive(msg, self.now, sender)
        except RemoteProtocolError as e:
            ev = Event(t=self.now, code="refused", text=str(e), uav=dst, level="warning")
            return [Publish(ev)]

    def run_until(self, done: Callable[[], bool], timeout_s: float = 60.0) -> None:
        end = self.now + timeout_s
        while not done():
            if self.now > end:
                raise AssertionError(f"harness timed out at t={self.now:.2f}")
            self.step()

    def submit(self, x: float, y: float, target_id: int | None = None):
        from agent.messages import TargetSubmit

        sub = decode(encode(TargetSubmit(target_id=target_id, x=float(x), y=float(y))))
        assert isinstance(sub, TargetSubmit)
        reply, actions = self.protos[self.coordinator].submit(sub, self.now, "gcs/test")
        self.handle(self.coordinator, actions)
        return reply

    def settle(self) -> None:
        """Let the committed plan finish (agents report arrival via their state)."""
        end = self.protos[self.coordinator].snapshot().plan_end
        while self.now < end:
            self.step()
        for u, p in self.protos.items():
            dests = {i: (x, y) for i, x, y in p.snapshot().dests}
            p.telemetry(*dests[u], self.now)
            self.velocity[u] = (0.0, 0.0)
        self.broadcast_states()

"""N protocol objects on an in-memory bus: seeded drops, delays, reordering, fake time."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from agent.config import SwarmConfig, parse
from agent.messages import Decision, Message, decode, encode
from agent.protocol import Fly, Hold, Phase, Publish, Send, SwarmProtocol
from planner import Point, Topology


def swarm_config(
    topo: Topology,
    pos: dict[int, Point],
    *,
    margin: float = 0.0,
    zenoh_base: int = 17450,
    **swarm: Any,
) -> SwarmConfig:
    """A swarm configuration around a planner topology (ports are never opened here)."""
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
        "uav": [
            {
                "id": u,
                "sysid": i + 1,
                "mavlink": f"udpin:127.0.0.1:{14540 + i}",
                "x": pos[u][0],
                "y": pos[u][1],
                "zenoh_listen": f"tcp/127.0.0.1:{zenoh_base + i}",
            }
            for i, u in enumerate(topo.ids)
        ],
    }
    return parse(data)


class Harness:
    """Deliver every agent's messages to the others, in a seeded random order.

    Each message is encoded and decoded on the way (so the wire schema is
    exercised), delayed by a random latency, and dropped with probability
    ``drop``. Time advances in steps of ``dt``; every agent ticks each step and
    publishes its state every ``state_every`` steps.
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
    ) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.drop = drop
        self.latency = latency
        self.dt = dt
        self.now = 1000.0
        self.protos = {u.id: SwarmProtocol(cfg, u.id, now=self.now) for u in cfg.uavs}
        self.queue: list[tuple[float, int, int, bytes]] = []
        self._n = itertools.count()
        self.decisions: list[Decision] = []
        self.flown: dict[int, list[Fly]] = {u: [] for u in self.protos}
        self.holds: dict[int, list[Hold]] = {u: [] for u in self.protos}
        self.published: list[Message] = []
        self.check = check
        self.silent: set[int] = set()
        self.drop_if: Callable[[int, Message], bool] = lambda dst, msg: False
        for p in self.protos.values():
            for q in self.protos:
                self.handle(p.me, p.peer_alive(q, self.now))
            p.set_phase(Phase.READY, self.now)
        self.broadcast_states()

    def handle(self, src: int, actions: list) -> None:
        if src in self.silent:
            return
        for a in actions:
            if isinstance(a, Publish):
                self.published.append(a.msg)
                is_new = isinstance(a.msg, Decision) and all(d.r != a.msg.r for d in self.decisions)
                if is_new and src == self.coordinator:  # repeats are not new decisions
                    self.decisions.append(a.msg)
                for dst in self.protos:
                    if dst != src:
                        self._enqueue(dst, a.msg)
            elif isinstance(a, Send):
                self._enqueue(a.uav, a.msg)
            elif isinstance(a, Fly):
                self.flown[src].append(a)
            elif isinstance(a, Hold):
                self.holds[src].append(a)

    def _enqueue(self, dst: int, msg: Message) -> None:
        if dst in self.silent or self.drop_if(dst, msg) or self.rng.random() < self.drop:
            return
        at = self.now + self.rng.uniform(*self.latency)
        heapq.heappush(self.queue, (at, next(self._n), dst, encode(msg)))

    @property
    def coordinator(self) -> int:
        return min(self.protos)

    def broadcast_states(self) -> None:
        for p in self.protos.values():
            self.handle(p.me, [Publish(p.state(self.now))])

    def step(self) -> None:
        self.now += self.dt
        # deliver in random order among those due (reordering)
        due = []
        while self.queue and self.queue[0][0] <= self.now:
            due.append(heapq.heappop(self.queue))
        self.rng.shuffle(due)
        for _, _, dst, payload in due:
            self.handle(dst, self.protos[dst].receive(decode(payload), self.now))
        for p in self.protos.values():
            self.handle(p.me, p.tick(self.now))
        if self.check is not None:
            self.check(self)

    def run_until(self, done: Callable[[], bool], timeout_s: float = 60.0) -> None:
        end = self.now + timeout_s
        k = 0
        while not done():
            if self.now > end:
                raise AssertionError(f"harness timed out at t={self.now:.2f}")
            self.step()
            k += 1
            if k % 10 == 0:
                self.broadcast_states()

    def submit(self, x: float, y: float, target_id: int | None = None):
        from agent.messages import TargetSubmit

        sub = decode(encode(TargetSubmit(target_id=target_id, x=float(x), y=float(y))))
        assert isinstance(sub, TargetSubmit)
        reply, actions = self.protos[self.coordinator].submit(sub, self.now)
        self.handle(self.coordinator, actions)
        return reply

    def settle(self) -> None:
        """Let the committed plan finish (agents report arrival via their state)."""
        c = self.protos[self.coordinator].committed
        if c.profile is not None:
            while self.now < c.profile.t_end:
                self.step()
        for p in self.protos.values():
            p.telemetry(*p.committed.dests[p.me], self.now)
        self.broadcast_states()

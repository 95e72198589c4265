"""Protocol agents on real Zenoh sessions with ideal airframes: in one process, or one each.

Each agent is a :class:`~agent.protocol.SwarmProtocol` behind its own
:class:`~agent.zenoh_bus.ZenohBus` (its own session, its own TCP endpoint on
loopback, multicast off) and its own thread; the airframe is ideal — it is
exactly where its committed leg says. Planning jobs run inline, their
results fed back with the clock read after them. Used by the Zenoh equivalence tests
(:class:`ZenohSwarm`, all in one process) and by the agent benchmark for
swarms too large to fly on the mock on two cores, one process per agent or
several (each still with its own session and thread, as :mod:`agent.host` hosts
full agents)::

    python -m tests.agent.zenoh_swarm --config swarm.toml --id 3 [--id 4 ...]

It lives with the tests because the tests use it; the benchmark, which sits
above both the product and its test harness, starts it from here.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from agent.config import SwarmConfig
from agent.errors import RemoteProtocolError
from agent.messages import Decision, Message, TargetSubmit
from agent.protocol import Compute, Publish, Send, SwarmProtocol
from agent.zenoh_bus import ZenohBus
from gcs.session import GcsError, Session, SwarmInfo
from tests.conditions import wait_until

from .harness import born, into_formation

__all__ = ["ZenohSwarm"]


class _Agent(threading.Thread):
    def __init__(
        self, cfg: SwarmConfig, me: int, swarm: ZenohSwarm | None, *, follow: bool = True
    ) -> None:
        super().__init__(daemon=True, name=f"agent-{me}")
        self.follow = follow
        self.cfg = cfg
        self.me = me
        self.swarm = swarm
        self.inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.bus = ZenohBus(cfg, me, self.inbox)
        now = time.time()
        self.proto = SwarmProtocol(cfg, me, now=born(cfg, now))
        into_formation(self.proto, now, cfg)
        self.halt = threading.Event()
        self.committed_at: dict[int, float] = {}
        self.refused: list[str] = []
        """The bus's refusals (``("bad", reason)``), in order: a healthy swarm has none."""

    def run(self) -> None:
        # The agent's own loop shape (agent.node): messages on arrival, periodic work at 20 Hz.
        period = 1.0 / self.cfg.timing.setpoint_hz
        next_tick = next_state = next_summary = time.time()
        while not self.halt.is_set():
            try:
                item = self.inbox.get(timeout=max(0.0, next_tick - time.time()))
            except queue.Empty:
                item = None
            if item is not None:
                self._execute(self._handle(item, time.time()))
                if time.time() < next_tick:
                    continue
            now = time.time()
            next_tick = max(next_tick + period, now)
            for st in self.bus.take_states():
                self._execute(self._handle(("msg", st), now))
            leg = self.proto.snapshot().leg
            self.proto.telemetry(*leg.setpoint(now)[0], now)
            self._execute(self.proto.tick(now))
            self.bus.serve_submissions(self.proto.snapshot().is_coordinator)
            if self.follow:
                self.bus.follow(self.proto.full_rate_peers(now))
            if now >= next_state:
                next_state = now + self.cfg.timing.state_period_s
                summary = now >= next_summary
                if summary:
                    next_summary = now + self.cfg.timing.summary_period_s
                self.bus.publish(self.proto.state(now), summary=summary)

    def _handle(self, item: tuple[Any, ...], now: float) -> list[Any]:
        try:
            if item[0] == "msg":
                return self.proto.receive(item[1], now, item[2] if len(item) > 2 else None)
            if item[0] == "alive":
                return self.proto.peer_alive(item[1], now)
            if item[0] == "lost":
                return self.proto.peer_lost(item[1], now)
            if item[0] == "submit":
                reply, actions = self.proto.submit(item[1], now, item[3])
                item[2](reply)
                return actions
            if item[0] == "bad":
                self.refused.append(item[1])
        except RemoteProtocolError:
            return []
        return []

    def _execute(self, actions: list[Any]) -> None:
        for a in actions:
            if isinstance(a, Publish):
                self.bus.publish(a.msg)
                if isinstance(a.msg, Decision) and self.swarm is not None:
                    self.swarm.record(self.me, a.msg)
            elif isinstance(a, Send):
                self.bus.send(a.uav, a.msg)
            elif isinstance(a, Compute):  # inline here, its result fed back at the clock after it
                try:
                    result: object = a.job()
                except Exception as e:
                    result = e
                self._execute(self.proto.computed(a.token, result, time.time()))
        r = self.proto.snapshot().committed_r
        if r not in self.committed_at:
            self.committed_at[r] = time.time()


class ZenohSwarm:
    """Start K agents and a ground-station session; stop them all on exit."""

    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg = cfg
        self.decisions: dict[int, Decision] = {}
        self.published: list[Message] = []
        self._lock = threading.Lock()
        self.agents = [_Agent(cfg, u.id, self) for u in cfg.uavs]
        self.gcs = Session(
            SwarmInfo(
                name=cfg.name,
                origin=(cfg.origin.lat, cfg.origin.lon, cfg.origin.alt),
                r_c=cfg.r_c,
                r_s=cfg.r_s,
                area=cfg.area,
                edges=cfg.edges,
                uavs=tuple(u.id for u in cfg.uavs),
                endpoints=tuple(u.zenoh_listen for u in cfg.uavs),
                addresses={u.id: u.address for u in cfg.uavs},
                zenoh=cfg.zenoh,
            )
        )

    def record(self, me: int, d: Decision) -> None:
        with self._lock:
            self.decisions.setdefault(d.r, d)

    def __enter__(self) -> ZenohSwarm:
        for a in self.agents:
            a.start()
        return self

    def __exit__(self, *exc: object) -> None:
        for a in self.agents:
            a.halt.set()
        for a in self.agents:
            a.join(timeout=2)
            a.bus.close()
        self.gcs.close()

    def drain_gcs(self) -> None:
        """Keep what the ground station heard."""
        self.published += [msg for _, _, msg, _ in self.gcs.drain() if msg is not None]

    def ready(self, timeout_s: float = 30.0) -> None:
        """Wait until the coordinator sees every agent alive and ready."""
        coord = min(self.agents, key=lambda a: a.me)
        wait_until(lambda: coord.proto.ready(time.time()), timeout_s, what="the swarm assembled")

    def submit(self, x: float, y: float) -> tuple[int, float]:
        """Submit a target through the ground station's session; return (id, time sent)."""
        t0 = time.time()
        for _ in range(20):
            try:
                reply = self.gcs.submit(TargetSubmit(x=float(x), y=float(y)), timeout_s=3.0)
            except GcsError:
                continue
            if reply.accepted and reply.target_id is not None:
                return reply.target_id, t0
            self.drain_gcs()  # a new coordinator is being elected: keep listening meanwhile
        raise TimeoutError("no coordinator took the target")

    def decision_for(self, target_id: int, timeout_s: float) -> Decision:
        """Wait for the decision on ``target_id``, as its coordinator published it."""

        def found() -> Decision | None:
            with self._lock:
                return next((d for d in self.decisions.values() if d.target_id == target_id), None)

        d: Decision = wait_until(found, timeout_s, 0.002, what=f"a decision for {target_id}")
        return d

    def all_committed(self, r: int, timeout_s: float) -> float:
        """Wait until every agent has applied decision ``r``; return when the last one did."""
        wait_until(
            lambda: all(r in a.committed_at for a in self.agents),
            timeout_s,
            0.002,
            what=f"decision {r} applied by every agent",
        )
        return max(a.committed_at[r] for a in self.agents)


def main() -> None:
    """Run protocol agents with ideal airframes (one per ``--id``) until SIGTERM."""
    import argparse
    import signal

    from agent.config import load

    ap = argparse.ArgumentParser(description="protocol agents with ideal airframes")
    ap.add_argument("--config", required=True)
    ap.add_argument("--id", type=int, action="append", required=True, help="repeat to host more")
    ap.add_argument(
        "--traffic",
        help="write each agent's traffic counts to this JSON file each second ({id}: its id)",
    )
    ap.add_argument(
        "--follow-all",
        action="store_true",
        help="hear every peer's state at the full rate (no ZenohBus.follow: the 'before')",
    )
    args = ap.parse_args()
    zenoh.init_log_from_env_or("error")  # Zenoh's own errors on stderr (RUST_LOG: more)
    cfg = load(args.config)
    agents = [_Agent(cfg, u, None, follow=not args.follow_all) for u in args.id]
    if args.traffic and len(agents) > 1 and "{id}" not in args.traffic:
        ap.error("--traffic needs {id} in the path when hosting several agents")

    def halt(*_: object) -> None:
        for a in agents:
            a.halt.set()

    signal.signal(signal.SIGTERM, halt)
    for a in agents:
        a.start()
    while any(a.is_alive() for a in agents):
        time.sleep(1.0)
        if args.traffic:
            for a in agents:
                _write_traffic(Path(args.traffic.replace("{id}", str(a.me))), a)
    for a in agents:
        a.bus.close()


def _write_traffic(path: Path, agent: _Agent) -> None:
    """The traffic counts, clock, peers heard and refusals of an agent, for the benchmark."""
    tmp = path.with_suffix(".tmp")
    heard = len(agent.proto.snapshot().states)
    data = {
        "t": time.time(),
        "heard": heard,
        "traffic": agent.bus.traffic(),
        "refused": agent.refused[-50:],
        "n_refused": len(agent.refused),
    }
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)  # atomically: the benchmark reads it meanwhile


if __name__ == "__main__":
    main()

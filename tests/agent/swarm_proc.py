"""A real swarm for system tests: `tpmp sitl` + one `tpmp agent` per UAV, as processes.

Ground truth comes from the mock's observer ports (GLOBAL_POSITION_INT of every
vehicle, read with pymavlink), never from the agents.
"""

from __future__ import annotations

import math
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from agent.config import SwarmConfig, load
from agent.geo import to_local
from agent.messages import Event, Message, TargetStatus, TargetSubmit
from agent.zenoh_bus import ZenohBus
from experiments.scenario import Scenario
from experiments.swarmfiles import write_swarm_files


def free_base(n: int, kind: int) -> int:
    """A port p with p .. p+n-1 free (UDP or TCP) on 127.0.0.1 right now."""
    for _ in range(200):
        base = random.randrange(20000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


class GroundTruth(threading.Thread):
    """Reads every vehicle's observer stream and keeps (t, vehicle index, x, y) samples."""

    def __init__(self, cfg: SwarmConfig, observer_base: int) -> None:
        super().__init__(daemon=True)
        self.cfg = cfg
        self.conns = [
            mavutil.mavlink_connection(f"udpin:127.0.0.1:{observer_base + i}", dialect="common")
            for i in range(len(cfg.uavs))
        ]
        self.samples: list[tuple[float, int, float, float]] = []
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            got = False
            for i, c in enumerate(self.conns):
                while (m := c.recv_match(type="GLOBAL_POSITION_INT", blocking=False)) is not None:
                    x, y = to_local(self.cfg.origin, m.lat / 1e7, m.lon / 1e7)
                    self.samples.append((time.time(), i, x, y))
                    got = True
            if not got:
                time.sleep(0.005)

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=2)
        for c in self.conns:
            c.close()

    def edge_lengths(self) -> list[tuple[float, float]]:
        """(time, longest Ẽ edge) at every sample, from each vehicle's latest position."""
        ids = [u.id for u in self.cfg.uavs]
        latest: dict[int, tuple[float, float]] = {}
        out = []
        for t, i, x, y in sorted(self.samples):
            latest[ids[i]] = (x, y)
            if len(latest) == len(ids):
                longest = max(math.dist(latest[a], latest[b]) for a, b in self.cfg.edges)
                out.append((t, longest))
        return out

    def rate_hz(self) -> float:
        """Samples per second per vehicle."""
        if len(self.samples) < 2:
            return 0.0
        span = self.samples[-1][0] - self.samples[0][0]
        return len(self.samples) / len(self.cfg.uavs) / span if span > 0 else 0.0


class Swarm:
    """Start a mock fleet and the agents for ``scenario``; stop everything on exit."""

    def __init__(self, scenario: Scenario, tmp: Path, *, flavour: str = "px4") -> None:
        k = len(scenario.uavs)
        self.files = write_swarm_files(
            scenario,
            tmp,
            name=f"t{random.randrange(1 << 30)}",
            mavlink_base=free_base(k, socket.SOCK_DGRAM),
            observer_base=free_base(k, socket.SOCK_DGRAM),
            zenoh_base=free_base(k, socket.SOCK_STREAM),
            flavour=flavour,
        )
        self.cfg = load(self.files.swarm)
        self.tmp = tmp
        self.procs: list[subprocess.Popen[bytes]] = []
        self.logs: list[Path] = []
        self.inbox: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.received: list[Message] = []
        self.received_at: list[float] = []

    def _spawn(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        log = self.tmp / f"{name}.log"
        self.logs.append(log)
        p = subprocess.Popen(
            [sys.executable, "-m", "tpmp", *args],
            stdout=log.open("wb"),
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.procs.append(p)
        return p

    def __enter__(self) -> Swarm:
        f = self.files
        self._spawn(
            "sitl",
            "sitl",
            "--config",
            str(f.sitl),
            "--base-port",
            str(f.mavlink_base),
            "--observer-base-port",
            str(f.observer_base),
        )
        self.truth = GroundTruth(self.cfg, f.observer_base)
        self.truth.start()
        self.agents = [
            self._spawn(f"agent{u.id}", "agent", "--config", str(f.swarm), "--id", str(u.id))
            for u in self.cfg.uavs
        ]
        self.bus = ZenohBus(self.cfg, None, self.inbox)
        return self

    def __exit__(self, *exc: object) -> None:
        self.bus.close()
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
        self.truth.stop()

    def pump(self, timeout_s: float = 0.1) -> None:
        """Collect what the swarm published."""
        try:
            item = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return
        if item[0] == "msg":
            self.received.append(item[1])
            self.received_at.append(time.time())

    def wait(self, pred: Any, timeout_s: float, what: str) -> None:
        deadline = time.time() + timeout_s
        while not pred():
            if time.time() > deadline:
                tails = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in self.logs)
                raise AssertionError(f"timed out waiting for {what}\n{tails}")
            self.pump()
            for p in self.agents:
                assert p.poll() is None, f"an agent exited with {p.returncode}"

    def ready(self) -> bool:
        states = {m.uav: m for m in self.received if type(m).__name__ == "State"}
        return len(states) == len(self.cfg.uavs) and all(
            s.phase == "ready" for s in states.values()
        )

    def submit(self, x: float, y: float) -> Any:
        for _ in range(10):
            reply = self.bus.submit(TargetSubmit(x=x, y=y))
            if reply is not None and (reply.accepted or "not the" not in reply.reason):
                return reply
            time.sleep(0.5)
        raise AssertionError("no coordinator answered")

    def statuses(self, status: str) -> dict[int, TargetStatus]:
        return {
            m.target_id: m
            for m in self.received
            if isinstance(m, TargetStatus) and m.status == status and m.target_id is not None
        }

    def events(self, code: str) -> list[Event]:
        return [m for m in self.received if isinstance(m, Event) and m.code == code]

"""A real swarm for system tests: gcs.local's processes, plus a test-side Zenoh bus."""

from __future__ import annotations

import queue
import time
from pathlib import Path
from typing import Any

from agent.config import load
from agent.messages import Event, Message, TargetStatus, TargetSubmit
from agent.zenoh_bus import ZenohBus
from experiments.scenario import Scenario
from gcs.local import LocalSwarm

__all__ = ["Swarm"]


class Swarm(LocalSwarm):
    """`tpmp sitl` + one `tpmp agent` per UAV, and a bus that hears everything they publish."""

    def __init__(self, scenario: Scenario, tmp: Path, *, flavour: str = "px4") -> None:
        super().__init__(scenario, tmp, flavour=flavour)
        self.cfg = load(self.files.swarm)
        self.inbox: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.received: list[Message] = []
        self.received_at: list[float] = []

    def __enter__(self) -> Swarm:
        super().__enter__()
        self.bus = ZenohBus(self.cfg, None, self.inbox)
        return self

    def __exit__(self, *exc: object) -> None:
        self.bus.close()
        super().__exit__(*exc)

    def pump(self, timeout_s: float = 0.1) -> None:
        """Collect what the swarm published."""
        for st in self.bus.take_states():
            self.received.append(st)
            self.received_at.append(time.time())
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
                raise AssertionError(f"timed out waiting for {what}\n{self.log_tails()}")
            self.pump()
            assert not self.dead_agents(), f"agents {self.dead_agents()} exited\n{self.log_tails()}"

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

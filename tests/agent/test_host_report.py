"""A dead hosted agent's end reaches the ground station: live Zenoh, plain TCP and mutual TLS.

The host reports it through a fresh session on the dead agent's endpoint,
under the dead agent's identity and key. The agents are dialled by that
session itself and match its key at once; the ground station, which listens
nowhere, has to redial the endpoint. So the report must wait for the ground
station, not for the first subscriber (the bug behind the backout of
issue 16's first merge): each case below fails if it puts as soon as an agent
matches.
"""

from __future__ import annotations

import queue
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from agent.config import SwarmConfig
from agent.host import report_event
from agent.messages import Event
from agent.zenoh_bus import ZenohBus
from gcs.local import free_port_base
from gcs.session import Session, SwarmInfo
from planner import Topology
from tests.agent.harness import swarm_config
from tests.security.helpers import Inbox, make_keys

pytestmark = [pytest.mark.live, pytest.mark.timeout(90)]

CHAIN = Topology([0, 1, 2], [(0, 1), (1, 2)])
POSITIONS = {0: (0.0, 0.0), 1: (50.0, 0.0), 2: (100.0, 0.0)}
DEAD = 2


def _config(tmp: Path, secure: bool) -> SwarmConfig:
    name = f"rep{'tls' if secure else 'tcp'}"
    port = free_port_base(3, socket.SOCK_STREAM)
    zenoh: dict[str, Any] | None = (  # None: plain TCP, insecure
        {"keys": str(make_keys(tmp / "keys", name, [0, 1, 2]))} if secure else None
    )
    return swarm_config(CHAIN, POSITIONS, zenoh=zenoh, zenoh_base=port, name=name)


def _info(cfg: SwarmConfig) -> SwarmInfo:
    """What a ground station reads of ``cfg``'s swarm file."""
    return SwarmInfo(
        name=cfg.name,
        origin=(cfg.origin.lat, cfg.origin.lon, 0.0),
        r_c=cfg.r_c,
        r_s=cfg.r_s,
        area=tuple(cfg.area),
        edges=tuple(cfg.edges),
        uavs=tuple(u.id for u in cfg.uavs),
        endpoints=tuple(u.zenoh_listen for u in cfg.uavs),
        addresses={},
        zenoh=cfg.zenoh,
    )


class Swarm:
    """Three agents' buses; :meth:`ground` opens the ground station."""

    def __init__(self, cfg: SwarmConfig) -> None:
        self.cfg = cfg
        self.buses: dict[int, ZenohBus] = {}
        self.inboxes: dict[int, Inbox] = {}
        self.gcs: Session | None = None
        for u in (0, 1, 2):
            q: queue.Queue[tuple[Any, ...]] = queue.Queue()
            self.buses[u] = ZenohBus(cfg, u, q)
            self.inboxes[u] = Inbox(q, self.buses[u])

    def ground(self) -> Session:
        self.gcs = Session(_info(self.cfg), identity="ops")
        return self.gcs

    def kill(self, uav: int) -> None:
        """Close ``uav``'s session, as its agent's ``Node.run`` does on the way out."""
        self.buses.pop(uav).close()

    def close(self) -> None:
        if self.gcs is not None:
            self.gcs.close()
        for b in self.buses.values():
            b.close()


@pytest.fixture(params=[False, True], ids=["tcp", "tls"])
def swarm(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Swarm]:
    sw = Swarm(_config(tmp_path, request.param))
    try:
        yield sw
    finally:
        sw.close()


def _wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.time() + timeout_s
    while not pred():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _ends(gcs: Session, seen: list[tuple[str, Event]]) -> list[tuple[str, Event]]:
    for _, key, msg, _ in gcs.drain(0.05):
        if isinstance(msg, Event) and msg.code == "agent_exited":
            seen.append((key, msg))
    return seen


def _event() -> Event:
    return Event(
        t=time.time(),
        code="agent_exited",
        text=f"UAV {DEAD}: the agent exited with status 3",
        uav=DEAD,
        level="error",
    )


def test_the_report_of_a_dead_agent_reaches_the_ground_station_that_redials(
    swarm: Swarm,
) -> None:
    gcs = swarm.ground()
    _wait(lambda: gcs.alive == {0, 1, 2}, 20, "the ground station hears every agent")
    swarm.kill(DEAD)
    _wait(lambda: DEAD not in gcs.alive, 10, "the ground station sees the agent gone")
    ev = _event()
    assert report_event(swarm.cfg, DEAD, ev)
    seen: list[tuple[str, Event]] = []
    _wait(lambda: _ends(gcs, seen), 10, "the agent's end at the ground station")
    key, got = seen[0]
    assert key == f"tpmp/{swarm.cfg.name}/uav/{DEAD}/events" and got == ev
    for u in (0, 1):  # the agents take it too: its key is its sender's
        box = swarm.inboxes[u]
        box.wait(lambda items: any(i[0] == "msg" and i[1] == ev for i in items), 10, f"UAV {u}")
        assert (ev, DEAD) in box.msgs() and not box.bad()


def test_the_report_waits_for_a_ground_station_that_comes_late(swarm: Swarm) -> None:
    swarm.kill(DEAD)
    ev = _event()
    done: list[bool] = []
    reporter = threading.Thread(target=lambda: done.append(report_event(swarm.cfg, DEAD, ev)))
    reporter.start()
    time.sleep(1.0)  # the scenario: the agents match the report's key within milliseconds
    assert reporter.is_alive(), "the report went out before any ground station was there"
    gcs = swarm.ground()
    seen: list[tuple[str, Event]] = []
    _wait(lambda: _ends(gcs, seen), 20, "the agent's end at the late ground station")
    reporter.join(10)
    assert done == [True] and seen[0][1] == ev

"""Keys, secured swarm configurations and hostile Zenoh sessions for the security tests."""

from __future__ import annotations

import json
import queue
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from agent.config import SwarmConfig
from agent.pki import init_keys
from gcs.local import free_port_base
from planner import Topology
from tests.agent.harness import swarm_config

__all__ = ["Inbox", "make_keys", "raw_session", "secure_config"]

CHAIN = Topology([0, 1, 2], [(0, 1), (1, 2)])
POSITIONS = {0: (0.0, 0.0), 1: (50.0, 0.0), 2: (100.0, 0.0)}


def make_keys(folder: Path, swarm: str, uavs: list[int], gcs: tuple[str, ...] = ("ops",)) -> Path:
    """A keys folder for ``swarm`` on loopback (``tpmp keys init``'s work)."""
    init_keys(folder, swarm, [(u, ["127.0.0.1"]) for u in uavs], gcs)
    return folder


def secure_config(keys: Path, swarm: str) -> SwarmConfig:
    """The three-UAV chain on TLS endpoints with ``keys``."""
    port = free_port_base(3, socket.SOCK_STREAM)
    return swarm_config(CHAIN, POSITIONS, zenoh={"keys": str(keys)}, zenoh_base=port, name=swarm)


def raw_session(
    connect: list[str],
    *,
    ca: Path | None = None,
    cert: Path | None = None,
    key: Path | None = None,
) -> zenoh.Session:
    """A Zenoh session built by hand, as a stranger would: no access rules of ours."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    tls: dict[str, Any] = {}
    if ca is not None:
        tls["root_ca_certificate"] = str(ca)
    if cert is not None and key is not None:
        tls |= {"connect_certificate": str(cert), "connect_private_key": str(key)}
        tls["enable_mtls"] = True
    if tls:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


class Inbox:
    """Everything one bus delivered, kept for assertions."""

    def __init__(self, q: queue.Queue[tuple[Any, ...]], bus: Any = None) -> None:
        self.q = q
        self.bus = bus
        """With a bus, each pump also takes its states, as the agent's loop does every tick
        (a state's refusal is found then)."""
        self.items: list[tuple[Any, ...]] = []
        self.states: list[Any] = []

    def pump(self, timeout_s: float = 0.05) -> None:
        if self.bus is not None:
            self.states += self.bus.take_states()
        try:
            self.items.append(self.q.get(timeout=timeout_s))
            while True:
                self.items.append(self.q.get_nowait())
        except queue.Empty:
            pass

    def wait(
        self, pred: Callable[[list[tuple[Any, ...]]], bool], timeout_s: float, what: str
    ) -> None:
        deadline = time.time() + timeout_s
        while not pred(self.items):
            if time.time() > deadline:
                raise AssertionError(f"timed out waiting for {what}; got {self.items[-10:]}")
            self.pump()

    def msgs(self) -> list[tuple[Any, Any]]:
        """``(message, sender)`` of every delivered message."""
        return [(i[1], i[2]) for i in self.items if i[0] == "msg"]

    def bad(self) -> list[str]:
        return [i[1] for i in self.items if i[0] == "bad"]

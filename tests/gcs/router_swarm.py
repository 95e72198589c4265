"""Protocol agents behind a real ``tpmp router``: what its tests and its restart benchmark share.

The router is a ``tpmp router --swarm F`` process in its own process group;
the agents are :class:`tests.agent.zenoh_swarm._Agent` threads, its Zenoh
clients.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

from agent.protocol.states import Membership
from gcs.local import wait_listening
from tests.agent.zenoh_swarm import _Agent

__all__ = ["kill", "one_swarm", "spawn", "start_router", "stop_agents"]


def spawn(*args: str, log: Path) -> subprocess.Popen[bytes]:
    """``python args…`` in a process group of its own, its output appended to ``log``."""
    with log.open("ab") as out:
        return subprocess.Popen(
            [sys.executable, *args], stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )


def kill(p: subprocess.Popen[bytes]) -> None:
    """SIGKILL ``p``'s process group (as a crash would end it) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=10)


def start_router(swarm: Path, port: int, log: Path) -> subprocess.Popen[bytes]:
    """A router for the swarm file ``swarm``, once it listens on ``port``."""
    p = spawn("-m", "tpmp", "router", "--swarm", str(swarm), log=log)
    wait_listening(port, p)
    return p


def stop_agents(agents: Iterable[_Agent]) -> None:
    """Halt every agent thread, then join it and close its Zenoh session."""
    agents = list(agents)
    for a in agents:
        a.halt.set()
    for a in agents:
        a.join(timeout=2)
        a.bus.close()


def one_swarm(agents: Mapping[int, _Agent]) -> bool:
    """The members agree on the topology, hear each other, miss nobody; the rest have left."""
    snaps = {u: a.proto.snapshot() for u, a in agents.items()}
    members = [s for s in snaps.values() if s.membership is Membership.MEMBER]
    views = {(s.version, s.members) for s in members}
    if len(views) != 1:
        return False
    ids = next(iter(views))[1]
    if {s.me for s in members} != set(ids) or any(s.gone for s in members):
        return False
    return all(s.membership is Membership.LEFT for u, s in snaps.items() if u not in ids)

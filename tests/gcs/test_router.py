"""Agents behind a ``tpmp router``: presence still works; the router's death holds the swarm.

A real router process (``tpmp router --swarm F``), protocol agents with ideal
airframes as its Zenoh clients (:mod:`tests.agent.zenoh_swarm`, the real
protocol and bus), and a ground-station session, all on loopback. Liveliness
tokens now reach an agent through the router, not over a link to each peer:
an agent killed behind it must still be seen lost by its neighbours (the
``neighbour_lost`` alarm, the hold); the router killed, every agent loses
every other at once and must hold without deciding anything; restarted on
the same port, the clients redial it one at a time and the heal must end in
one swarm (before the backing rule it could split it, ``docs/protocol.md``,
"Routers"; ``benchmarks/router_restart.py`` counts more trials).
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.config import SwarmConfig, load
from agent.messages import Alarm
from agent.protocol import Phase, Snapshot
from experiments.scenario import generate
from experiments.swarmfiles import write_swarm_files
from gcs.local import free_port_base
from gcs.session import Session, SwarmInfo
from tests.agent.zenoh_swarm import _Agent
from tests.conditions import wait_until
from tests.gcs.router_swarm import kill, one_swarm, spawn, start_router, stop_agents

pytestmark = [pytest.mark.live, pytest.mark.timeout(180)]

K = 3


@contextlib.contextmanager
def _router(swarm: Path, port: int, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    p = start_router(swarm, port, log)
    try:
        yield p
    finally:
        if p.poll() is None:
            kill(p)


def _swarm(tmp_path: Path) -> tuple[Path, int, SwarmConfig]:
    """A K-UAV swarm file whose every node is a client of a router on a fresh port."""
    port = free_port_base(1, socket.SOCK_STREAM)
    files = write_swarm_files(
        generate(K, 0, 2),
        tmp_path,
        name=f"rt{port}",
        zenoh_base=free_port_base(K, socket.SOCK_STREAM),
        router=f"tcp/127.0.0.1:{port}",
    )
    cfg = load(files.swarm)
    assert cfg.zenoh.mode == "client"
    return files.swarm, port, cfg


@contextlib.contextmanager
def _agents(cfg: SwarmConfig, ids: list[int]) -> Iterator[dict[int, _Agent]]:
    agents = {u: _Agent(cfg, u, None) for u in ids}
    for a in agents.values():
        a.start()
    try:
        yield agents
    finally:
        stop_agents(agents.values())


def _snaps(agents: dict[int, _Agent]) -> dict[int, Snapshot]:
    """Every agent's protocol state, frozen, by id."""
    return {u: a.proto.snapshot() for u, a in agents.items()}


def _epoch(a: _Agent) -> tuple[int, int]:
    """An agent's committed round and topology version."""
    s = a.proto.snapshot()
    return s.committed_r, s.version


def _assembled(agents: dict[int, _Agent], k: int) -> bool:
    """Every agent hears every other's token and holds a state of each."""
    snaps = [(a.me, a.proto.snapshot()) for a in agents.values()]
    return all(len(set(s.alive) - {u}) == k - 1 and len(s.states) == k - 1 for u, s in snaps)


def test_an_agent_killed_behind_the_router_is_lost_to_its_neighbours(tmp_path: Path) -> None:
    swarm, port, cfg = _swarm(tmp_path)
    victim = max(u.id for u in cfg.uavs)
    neighbours = {a for e in cfg.edges for a in e if victim in e} - {victim}
    with _router(swarm, port, tmp_path / "router.log"):
        proc = spawn(
            "-m",
            "tests.agent.zenoh_swarm",
            "--config",
            str(swarm),
            "--id",
            str(victim),
            log=tmp_path / "victim.log",
        )
        try:
            with (
                _agents(cfg, [u.id for u in cfg.uavs if u.id != victim]) as agents,
                Session(SwarmInfo.load(swarm), connect_timeout_s=20) as gcs,
            ):
                wait_until(
                    lambda: _assembled(agents, K), 60, what="the swarm assembled through the router"
                )
                coord = agents[min(agents)]
                wait_until(lambda: coord.proto.ready(time.time()), 30, what="the coordinator ready")
                assert all(a.refused == [] for a in agents.values())
                gcs.drain()
                killed = time.time()
                kill(proc)
                wait_until(
                    lambda: all(victim not in agents[n].proto.snapshot().alive for n in neighbours),
                    10,
                    what="the victim's token gone",
                )
                lost_after = time.time() - killed
                alarms: list[Alarm] = []

                def alarmed() -> bool:
                    alarms.extend(m for _, _, m, _ in gcs.drain(0.1) if isinstance(m, Alarm))
                    return {
                        a.uav for a in alarms if a.kind == "neighbour_lost" and a.peer == victim
                    } >= neighbours

                wait_until(alarmed, 10, what="neighbour_lost alarms from the victim's neighbours")
                assert lost_after < 2 * cfg.zenoh.lease_ms / 1000 + 1.0
                wait_until(
                    lambda: all(victim not in a.proto.snapshot().members for a in agents.values()),
                    30,
                    what="the survivors re-linked around the victim (Alg. 5)",
                )
        finally:
            if proc.poll() is None:
                kill(proc)


def test_the_routers_death_loses_every_neighbour_and_the_swarm_holds(tmp_path: Path) -> None:
    swarm, port, cfg = _swarm(tmp_path)
    ids = [u.id for u in cfg.uavs]
    with _router(swarm, port, tmp_path / "router.log") as router, _agents(cfg, ids) as agents:
        wait_until(lambda: _assembled(agents, K), 60, what="the swarm assembled through the router")
        coord = agents[min(ids)]
        wait_until(lambda: coord.proto.ready(time.time()), 30, what="the coordinator ready")
        before = {u: _epoch(a) for u, a in agents.items()}
        kill(router)
        wait_until(
            lambda: all(set(a.proto.snapshot().alive) <= {a.me} for a in agents.values()),
            10,
            what="every peer lost at every agent",
        )
        wait_until(
            lambda: all(a.proto.snapshot().phase is Phase.HOLD for a in agents.values()),
            5,
            what="every agent holding",
        )
        time.sleep(3.0)  # long enough for a coordinator to decide a recovery, were it to
        for u, a in agents.items():
            s = a.proto.snapshot()
            assert s.phase is Phase.HOLD, f"UAV {u} in {s.phase}"
            assert not s.quorum, f"UAV {u} thinks it speaks for the swarm"
            assert (s.committed_r, s.version) == before[u], f"UAV {u} decided alone"
            assert set(s.gone) == set(ids) - {u}


@pytest.mark.timeout(150)
def test_a_router_restarted_under_the_swarm_heals_intoone_swarm(tmp_path: Path) -> None:
    """SIGKILLed and started again on its port, four times: each heal ends in one swarm.

    Every agent loses every other, holds, and the clients come back one at a
    time; the swarm either takes everyone back or, if a majority backed a
    recovery first, removes one UAV, which hears it and leaves. Never two
    topologies under one version (``tests/agent/test_recovery_backing.py``
    replays the order that split it, deterministically).
    """
    for trial in range(4):
        run = tmp_path / f"trial{trial}"
        run.mkdir()
        _restart_under_the_swarm(run, trial)


def _restart_under_the_swarm(run: Path, trial: int) -> None:
    """One trial: the swarm assembled and ready, the router killed and started again."""
    swarm, port, cfg = _swarm(run)
    ids = [u.id for u in cfg.uavs]
    with _router(swarm, port, run / "router.log") as router, _agents(cfg, ids) as agents:
        wait_until(lambda: _assembled(agents, K), 60, what="the swarm assembled")
        coord = agents[min(ids)]
        wait_until(lambda: coord.proto.ready(time.time()), 30, what="the coordinator ready")
        kill(router)
        wait_until(
            lambda: all(set(a.proto.snapshot().alive) <= {a.me} for a in agents.values()),
            10,
            what="every peer lost at every agent",
        )
        time.sleep(2.0)  # the router is down ~3 s in all, as in the measured split
        with _router(swarm, port, run / "router2.log"):
            wait_until(lambda: one_swarm(agents), 40, what=f"trial {trial}: one swarm")
            time.sleep(2.0)  # a conflicting decision, had one been made, shows by now
            ends = {u: (s.version, s.members) for u, s in _snaps(agents).items()}
            assert one_swarm(agents), f"trial {trial}: {ends}"

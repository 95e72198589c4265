"""System tests: real `tpmp sitl` and `tpmp agent` processes over UDP and Zenoh on loopback."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from agent.messages import HelpRequest, State, encode

from .swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(400)]


def garbage(sw: Swarm, victim: int) -> None:
    """Malformed, invalid and hostile messages at one agent and the swarm's keys."""
    k = sw.gcs.keys
    far = next(u for u in sw.cfg.topology.ids if u not in sw.cfg.topology.neighbors(victim))
    payloads = [
        b"\x00\xff garbage",
        b"{",
        b'{"type":"help","r":1}',
        b'{"type":"state","uav":3,"t":1,"phase":"ready","x":1e999}',
        b'{"type":"root","r":1,"root":2,"v":99}',
        encode(State(uav=77, t=time.time(), phase="ready")),  # unknown UAV id
        encode(HelpRequest(r=1, req=1, src=far, dst=victim, aim_x=0, aim_y=0, src_x=0, src_y=0)),
        b"x" * 2_000_000,
    ]
    for p in payloads:
        for key in (k.inbox(victim, far), k.plan(far), k.state(3), k.command("ops")):
            sw.gcs.z.put(key, p)


def test_swarm_covers_targets_keeps_the_topology_and_survives_garbage(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    with Swarm(small_swarm(5, 7), tmp_path) as sw:
        sw.wait(sw.ready, 90, "every agent in formation")
        refused = sw.submit(5000.0, 0.0)
        assert not refused.accepted and "outside the operating area" in refused.reason
        ids = []
        for i in range(4):
            if i == 2:
                garbage(sw, victim=2)
            reply = sw.submit(*rng.uniform(-150, 150, 2))
            assert reply.accepted, reply
            ids.append(reply.target_id)
            for _ in range(20):
                sw.pump(0.1)
        sw.wait(lambda: set(ids) <= set(sw.statuses("covered")), 240, "every target covered")
        assert not sw.statuses("given_up")
        assert any(
            getattr(m, "status", "") == "refused" and "outside" in m.reason for m in sw.received
        ), "the refusal reached the ground station with its reason"
        assert any(e.uav == 2 for e in sw.events("refused")), "garbage was reported"
        assert all(p.poll() is None for p in sw.agents.values())
        assert sw.truth.rate_hz() >= 10.0
        longest = max(length for _, length in sw.truth.edge_lengths())
        print(f"longest edge in ground truth: {longest:.2f} m (r_c = {sw.cfg.r_c:g} m)")
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth"
        assert not sw.events("hold")


def test_ardupilot_flavour_swarm(tmp_path: Path) -> None:
    """The same agents fly ArduCopter's conventions (GUIDED, relative takeoff, speed reset)."""
    rng = np.random.default_rng(11)
    with Swarm(small_swarm(5, 11), tmp_path, flavour="ardupilot") as sw:
        sw.wait(sw.ready, 90, "every agent in formation")
        ids = [sw.submit(*rng.uniform(-120, 120, 2)).target_id for _ in range(2)]
        sw.wait(lambda: set(ids) <= set(sw.statuses("covered")), 200, "every target covered")
        modes = {m.mode for m in sw.received if type(m).__name__ == "State"}
        assert "GUIDED" in modes
        longest = max(length for _, length in sw.truth.edge_lengths())
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth"

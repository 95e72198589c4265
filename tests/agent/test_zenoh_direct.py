"""The bus runs its Zenoh callbacks where the samples arrive: no Python thread per declaration.

zenoh-python's default callback hands each sample to a Python thread of its
own per subscriber; an agent declares about ten (its subscriptions, the
liveliness subscriber, the queryable), so a host of many agents paid
hundreds of idle threads and a thread wake-up per sample (issue 16). Real
Zenoh sessions on loopback: two protocol agents still hear each other's
states, their liveliness and a ground station's submission, with no
``pyo3-closure`` thread started.
"""

from __future__ import annotations

import socket
import threading

import pytest

from gcs.local import free_port_base
from planner import Point, Topology
from tests.agent.zenoh_swarm import ZenohSwarm
from tests.conditions import wait_until

from .harness import swarm_config

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def _closure_threads() -> int:
    return sum(1 for t in threading.enumerate() if "pyo3-closure" in t.name)


def test_callbacks_run_on_zenoh_threads_and_everything_still_arrives() -> None:
    before = _closure_threads()
    topo = Topology(range(2), [(0, 1)])
    pos: dict[int, Point] = {0: (0.0, 0.0), 1: (40.0, 0.0)}
    port = free_port_base(2, socket.SOCK_STREAM)
    with ZenohSwarm(swarm_config(topo, pos, margin=2.0, zenoh_base=port, name="direct")) as sw:
        sw.ready(30.0)  # liveliness and states went both ways
        for a in sw.agents:
            other = 1 - a.me
            wait_until(lambda a=a, o=other: a.bus.states_heard().get(o, 0) >= 3, 10, what="states")
        target_id, _ = sw.submit(10.0, 10.0)  # a query to the coordinator's queryable, answered
        sw.decision_for(target_id, 20.0)
        assert _closure_threads() == before, [t.name for t in threading.enumerate()]

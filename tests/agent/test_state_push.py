"""Fresh states (issue 15): while moving, each position report goes to the Ẽ-neighbours at once.

Real Zenoh sessions on loopback (one :class:`~agent.zenoh_bus.ZenohBus` per
UAV of a chain 0 - 1 - 2): UAV 0 pushes a state per report
(:class:`~agent.state_push.StatePush`), UAV 1 follows it (its neighbour),
UAV 2 does not (it hears summaries). Counts and stamps, not timings: every
report reaches the neighbour as its own state, carrying that report's time
and position, and none reaches the non-neighbour.
"""

from __future__ import annotations

import queue
import socket
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

import pytest

from agent.messages import State
from agent.state_push import StatePush
from agent.zenoh_bus import ZenohBus
from gcs.local import free_port_base
from planner import Point, Topology
from tests.conditions import wait_until

from .harness import swarm_config

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]

TEMPLATE = State(uav=0, t=100.0, phase="moving", x=0.0, y=0.0, epoch=3, version=1, armed=True)


@contextmanager
def chain() -> Iterator[dict[int, ZenohBus]]:
    """Buses of UAVs 0, 1 and 2 on a chain; 1 follows 0's full-rate state, 2 nobody's."""
    topo = Topology(range(3), [(0, 1), (1, 2)])
    pos: dict[int, Point] = {i: (60.0 * i, 0.0) for i in range(3)}
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(topo, pos, margin=2.0, zenoh_base=port, name="push1")
    with ExitStack() as stack:
        buses: dict[int, ZenohBus] = {}
        for u in range(3):
            inbox: queue.Queue[tuple[Any, ...]] = queue.Queue()
            buses[u] = ZenohBus(cfg, u, inbox)
            stack.callback(buses[u].close)
        buses[1].follow({0})
        buses[2].follow(set())
        wait_until(lambda: buses[1].followed() == frozenset({0}), 10, what="1 follows 0")
        wait_until(lambda: buses[2].followed() == frozenset(), 10, what="2 follows nobody")
        yield buses


def test_every_report_reaches_the_neighbour_and_no_other() -> None:
    with chain() as buses:
        push = StatePush(buses[0].publish)
        push.on_fix(1.0, 2.0, 3.0, 4.0, 20.0, 101.0)
        assert push.pushed == 0  # not armed: the loop's states only
        push.arm(TEMPLATE)

        t = [101.0]
        seen: list[State] = []

        def latest(bus: ZenohBus) -> float | None:
            """The time of UAV 0's latest state taken at ``bus``."""
            seen[:0] = [s for s in bus.take_states() if s.uav == 0]
            return seen[0].t if seen else None

        def probe() -> bool:  # until the neighbour's subscription reached UAV 0's session
            t[0] += 0.1
            push.on_fix(5.0, 0.0, 10.0, 0.0, 20.0, t[0])
            return buses[1].states_heard().get(0, 0) > 0

        wait_until(probe, 10, what="UAV 1 hears UAV 0's pushed states")
        push.on_fix(5.0, 0.0, 10.0, 0.0, 20.0, 150.0)  # behind it (in order), every probe is in
        wait_until(lambda: latest(buses[1]) == 150.0, 10, what="the last probe at UAV 1")
        before, pushed = buses[1].states_heard()[0], push.pushed
        reports = [(200.0 + 0.1 * i, 10.0 + i, -3.0, 12.0, 0.5) for i in range(20)]
        for ti, x, y, vx, vy in reports:
            push.on_fix(x, y, vx, vy, 21.0, ti)
        push.on_fix(0.0, 0.0, 0.0, 0.0, 21.0, 200.0)  # an older report: not pushed again
        assert push.pushed == pushed + 20
        ti, x, y, vx, vy = reports[-1]
        wait_until(lambda: latest(buses[1]) == ti, 10, what="the last report at the neighbour")
        assert buses[1].states_heard()[0] == before + 20  # every report, as one state each
        last = seen[0]
        assert (last.t, last.x, last.y, last.vx, last.vy, last.alt) == (ti, x, y, vx, vy, 21.0)
        assert (last.phase, last.epoch, last.version, last.armed) == ("moving", 3, 1, True)
        assert push.pushed_at == ti

        # the summary still goes to everyone; the non-neighbour hears only that
        buses[0].publish(TEMPLATE, summary=True)
        wait_until(lambda: buses[2].states_heard().get(0, 0) >= 1, 10, what="UAV 2 hears it")
        assert buses[2].states_heard()[0] == 1, "the non-neighbour heard pushed states"

        push.arm(None)  # the loop says it stopped moving
        push.on_fix(50.0, 0.0, 0.0, 0.0, 21.0, 300.0)
        assert push.pushed == pushed + 20


def test_a_bad_report_or_a_failed_put_publishes_nothing_and_raises_nothing() -> None:
    sent: list[State] = []

    def put(s: State) -> None:
        if s.x < 0:
            raise RuntimeError("session closed")
        sent.append(s)

    push = StatePush(put)
    push.arm(TEMPLATE)
    push.on_fix(float("nan"), 0.0, 0.0, 0.0, 20.0, 101.0)
    push.on_fix(1.0, 0.0, 0.0, 0.0, 20.0, 99.0)  # older than the loop's own state
    push.on_fix(-1.0, 0.0, 0.0, 0.0, 20.0, 102.0)  # the put fails: logged, not counted
    push.on_fix(1.0, 0.0, 0.0, 0.0, float("nan"), 103.0)  # no altitude: the loop's
    assert [(s.t, s.alt) for s in sent] == [(103.0, 0.0)]
    assert push.pushed == 1 and push.pushed_at == 103.0

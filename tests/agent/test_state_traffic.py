"""State traffic follows the topology: Ẽ-neighbours at the full rate, everyone else in summaries.

Real Zenoh sessions on loopback (:class:`~tests.agent.zenoh_swarm.ZenohSwarm`,
protocol agents with ideal airframes). Counts, not timings: what a UAV hears
from a peer is compared with what that peer put in the same window, so a
loaded machine that publishes less often changes nothing.
"""

from __future__ import annotations

import socket
import time

import pytest

from agent.config import parse
from agent.errors import ConfigError
from agent.keys import Keys
from agent.messages import JoinRequest, Reconfigure, State
from agent.protocol import Snapshot
from agent.wire import check_sender
from gcs.local import free_port_base
from planner import Point, Topology
from tests.agent.zenoh_swarm import ZenohSwarm
from tests.conditions import wait_until

from .harness import swarm_config
from .test_config import demo

pytestmark = [pytest.mark.live, pytest.mark.timeout(120)]

WINDOW_S = 4.0


def switched(s: Snapshot, to: Topology) -> bool:
    """True once the agent flies ``to``: decided, past its switch, not cut short."""
    return s.edges == to.edges and time.time() >= s.t_switch and not s.interrupted


def line(name: str) -> ZenohSwarm:
    """Four UAVs on a chain 0 - 1 - 2 - 3, 60 m apart (r_c = 70 m)."""
    topo = Topology(range(4), [(0, 1), (1, 2), (2, 3)])
    pos: dict[int, Point] = {i: (60.0 * i, 0.0) for i in range(4)}
    port = free_port_base(4, socket.SOCK_STREAM)
    return ZenohSwarm(swarm_config(topo, pos, margin=2.0, zenoh_base=port, name=name))


def window(sw: ZenohSwarm) -> tuple[dict[int, dict[int, int]], dict[int, tuple[int, int]]]:
    """Over :data:`WINDOW_S`: states each UAV heard from each peer, and (full, summary) put."""

    def snap() -> tuple[dict[int, dict[int, int]], dict[int, tuple[int, int]]]:
        heard = {a.me: a.bus.states_heard() for a in sw.agents}
        put = {}
        for a in sw.agents:
            out = a.bus.traffic()["out"]
            put[a.me] = (out.get("state", (0, 0))[0], out.get("summary", (0, 0))[0])
        return heard, put

    h0, p0 = snap()
    time.sleep(WINDOW_S)
    h1, p1 = snap()
    heard = {u: {v: n - h0[u].get(v, 0) for v, n in h1[u].items()} for u in h1}
    put = {u: (p1[u][0] - p0[u][0], p1[u][1] - p0[u][1]) for u in p1}
    return heard, put


def full_rate(
    heard: dict[int, dict[int, int]], put: dict[int, tuple[int, int]], u: int, v: int
) -> None:
    """UAV ``u`` heard (nearly) every state ``v`` put, full-rate and summaries."""
    sent = sum(put[v])
    assert sent >= 0.4 * WINDOW_S / 0.2, f"UAV {v} put only {sent} states"
    assert heard[u].get(v, 0) >= 0.8 * sent - 2, f"UAV {u} heard {heard[u].get(v)} of {v}'s {sent}"


def summary_rate(
    heard: dict[int, dict[int, int]], put: dict[int, tuple[int, int]], u: int, v: int
) -> None:
    """UAV ``u`` heard only ``v``'s summaries, about one a second."""
    summaries = put[v][1]
    assert 0.5 * WINDOW_S <= summaries <= 1.5 * WINDOW_S + 1, f"UAV {v}: {summaries} summaries"
    got = heard[u].get(v, 0)
    assert 1 <= got <= summaries + 2, f"UAV {u} heard {got} states of {v}, {summaries} summaries"
    assert got < 0.5 * sum(put[v]), f"UAV {u} heard {got} of {v}'s {sum(put[v])}: not summaries"


def test_the_summary_key_carries_its_own_uavs_state_only() -> None:
    k = Keys("demo")
    st = State(uav=3, t=1.0, phase="ready")
    assert k.summary(3) == "tpmp/demo/uav/3/summary" and k.sender(k.summary(3)) == 3
    assert check_sender(k.summary(3), 3, st, 0) is None
    assert check_sender(k.summary(2), 2, st, 0) == "state names UAV 3 but came from UAV 2"
    join = JoinRequest(t=1.0, uav=3, x=0.0, y=0.0)
    assert check_sender(k.summary(3), 3, join, 0) == "a join does not belong on .../summary"


@pytest.mark.parametrize("period", [0.1, 5.5, -1.0])
def test_a_summary_period_out_of_bounds_is_refused(period: float) -> None:
    data = demo()
    data.setdefault("timing", {})["summary_period_s"] = period
    with pytest.raises(ConfigError, match="summary_period_s"):
        parse(data)


def test_neighbours_at_the_full_rate_the_rest_in_summaries() -> None:
    with line("traffic1") as sw:
        sw.ready()
        by = {a.me: a for a in sw.agents}
        wait_until(
            lambda: by[2].bus.followed() == frozenset({1, 3}), 10, what="UAV 2 follows 1 and 3"
        )
        wait_until(lambda: by[3].bus.followed() == frozenset({2}), 10, what="UAV 3 follows 2")
        assert by[0].bus.followed() is None  # the coordinator hears everyone's
        heard, put = window(sw)
    full_rate(heard, put, 2, 1)  # the middle hears both its neighbours at the full rate
    full_rate(heard, put, 2, 3)
    summary_rate(heard, put, 2, 0)  # and the coordinator, no neighbour of it, in summaries
    full_rate(heard, put, 3, 2)
    summary_rate(heard, put, 3, 1)  # the end hears the far end in summaries only
    summary_rate(heard, put, 3, 0)
    for v in (1, 2, 3):
        full_rate(heard, put, 0, v)  # the coordinator's swarm-wide view


def test_a_topology_change_moves_the_subscriptions() -> None:
    with line("traffic2") as sw:
        sw.ready()
        by = {a.me: a for a in sw.agents}
        wait_until(lambda: by[3].bus.followed() == frozenset({2}), 10, what="UAV 3 follows 2")
        star = Topology(range(4), [(0, 1), (1, 2), (1, 3)])  # (1, 3) is 120 m now: a move
        sw.gcs.command(Reconfigure(edges=list(star.edges), method="shrink"))
        wait_until(
            lambda: all(switched(a.proto.snapshot(), star) for a in sw.agents),
            60,
            what="every UAV switched to the star",
        )
        wait_until(lambda: by[3].bus.followed() == frozenset({1}), 10, what="UAV 3 follows 1 now")
        wait_until(lambda: by[2].bus.followed() == frozenset({1}), 10, what="UAV 2 follows 1 now")
        heard, put = window(sw)
    full_rate(heard, put, 3, 1)
    summary_rate(heard, put, 3, 2)  # its old neighbour: summaries only
    summary_rate(heard, put, 2, 3)
    full_rate(heard, put, 1, 3)

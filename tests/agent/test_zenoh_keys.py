"""The bus on an open (insecure) swarm: senders from keys, and the checks that need no ACL.

Without access control anyone reachable can put on any key, so these checks
are only defence in depth; ``tests/security/`` runs the same traffic with
mutual TLS and access control.
"""

from __future__ import annotations

import queue
import socket
import time
from typing import Any

import pytest

from agent.keys import Keys
from agent.messages import Command, HelpRequest, JoinRequest, State, encode
from agent.zenoh_bus import STATE_RING, ZenohBus
from gcs.local import free_port_base
from tests.conditions import wait_until
from tests.security.helpers import CHAIN, POSITIONS, Inbox, raw_session

from .harness import swarm_config

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]

PROBE = State(uav=1, t=1.0, phase="ready")
"""A valid state of UAV 1 on its own key: what :func:`reached` puts until the bus has one."""


def reached(bus: ZenohBus, peer: Any) -> None:
    """Until a put from ``peer`` reaches ``bus`` (one right after opening can be lost)."""

    def arrived() -> bool:
        peer.put(bus.keys.state(1), encode(PROBE))
        return bool(bus.take_states())

    wait_until(arrived, 10.0, 0.1, "a put from the peer reaching the bus")


def marker(box: Inbox, peer: Any, keys: Keys, t: float) -> None:
    """Put a join request of UAV 2 stamped ``t`` last and wait for it: the bus handles one
    session's puts in order, so everything put before it has been delivered (or refused)."""
    mark = JoinRequest(t=t, uav=2, x=0.0, y=0.0)
    peer.put(keys.plan(2), encode(mark))
    box.wait(lambda items: any(i[0] == "msg" and i[1] == mark for i in items), 10, "the marker")
    box.pump(0.01)  # states put before it wait in the ring: taken (and refused) now


def test_items_carry_the_sender_and_contradictions_are_refused() -> None:
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(CHAIN, POSITIONS, zenoh_base=port, name="open")
    q: queue.Queue[tuple[Any, ...]] = queue.Queue()
    bus = ZenohBus(cfg, 0, q)
    box = Inbox(q, bus)
    peer = raw_session([cfg.uav(0).zenoh_listen])
    try:
        k = bus.keys
        reached(bus, peer)
        bid = JoinRequest(t=1.0, uav=2, x=0.0, y=0.0)
        help_ = HelpRequest(r=1, req=1, src=1, dst=0, aim_x=0, aim_y=0, src_x=0, src_y=0)
        hold = Command(cmd="hold", t=time.time(), nonce="abc")
        for _ in range(3):
            peer.put(k.plan(1), encode(bid))  # UAV 2's request on UAV 1's key
            peer.put(k.state(1), encode(State(uav=2, t=time.time(), phase="ready")))
            peer.put(k.plan(2), encode(bid))
            peer.put(k.inbox(0, 1), encode(help_))
            peer.put(k.command("ops"), encode(hold))  # three puts, one nonce: taken once
        marker(box, peer, k, 99.0)
        msgs = [(m, s) for m, s in box.msgs() if not (isinstance(m, JoinRequest) and m.t == 99.0)]
        assert (bid, 2) in msgs and (help_, 1) in msgs and (hold, "gcs/ops") in msgs
        assert msgs.count((hold, "gcs/ops")) == 1
        assert all(m != bid or s == 2 for m, s in msgs)
        assert any("join names UAV 2 but came from UAV 1" in b for b in box.bad())
        assert any("state names UAV 2 but came from UAV 1" in b for b in box.bad())
        assert all(s == PROBE for s in box.states + bus.take_states())  # never UAV 2's
    finally:
        peer.close()
        bus.close()


def test_a_flood_of_bad_messages_is_reported_in_summary() -> None:
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(CHAIN, POSITIONS, zenoh_base=port, name="flood")
    q: queue.Queue[tuple[Any, ...]] = queue.Queue()
    bus = ZenohBus(cfg, 0, q)
    box = Inbox(q, bus)
    peer = raw_session([cfg.uav(0).zenoh_listen])
    try:
        k = bus.keys
        forged = encode(State(uav=2, t=time.time(), phase="ready"))
        reached(bus, peer)
        for _ in range(300):
            peer.put(k.state(1), forged)
        box.wait(lambda items: len([i for i in items if i[0] == "bad"]) >= 5, 10, "refusals")
        deadline = time.time() + 10
        while not any("more refused unreported" in b for b in box.bad()):
            assert time.time() < deadline, box.bad()[-3:]
            peer.put(k.state(1), forged)  # once the second is over, this one is reported
            box.pump(0.2)
        reports = box.bad()
        assert len(reports) <= 2 * 10 + 5, len(reports)  # not one per message
        summary = next(b for b in reports if "more refused unreported" in b)
        assert int(summary.rsplit("(and ", 1)[1].split()[0]) >= 200
    finally:
        peer.close()
        bus.close()


def test_states_wait_in_a_bounded_ring_and_the_newest_of_each_uav_is_taken() -> None:
    """States are decoded when the loop takes them (no per-sample callback); a flood leaves
    at most the ring's length, and a summary arriving after a newer state loses."""
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(CHAIN, POSITIONS, zenoh_base=port, name="ring")
    q: queue.Queue[tuple[Any, ...]] = queue.Queue()
    bus = ZenohBus(cfg, 0, q)
    peer = raw_session([cfg.uav(0).zenoh_listen])
    try:
        k = bus.keys
        box = Inbox(q)  # (no bus: this test takes the states itself)
        reached(bus, peer)
        bus.take_states()  # (a late probe may still come: older than the flood, it loses)
        before = bus.states_heard().get(1, 0)
        n = STATE_RING + 200
        for i in range(n):
            peer.put(k.state(1), encode(State(uav=1, t=10.0 + i, phase="ready")))
        peer.put(k.summary(1), encode(State(uav=1, t=5.0, phase="ready")))  # older, last
        peer.put(k.summary(2), encode(State(uav=2, t=7.0, phase="ready")))
        marker(box, peer, k, 98.0)  # the flood is in the ring
        got = {s.uav: s.t for s in bus.take_states()}
        assert got == {1: 10.0 + n - 1, 2: 7.0}
        decoded = bus.states_heard()[1] - before
        assert STATE_RING // 2 <= decoded <= STATE_RING + 1, decoded  # the ring's, + summary
        assert not [i for i in box.items if i[0] == "msg" and isinstance(i[1], State)]
    finally:
        peer.close()
        bus.close()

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

from agent.messages import Command, HelpRequest, JoinRequest, State, encode
from agent.zenoh_bus import STATE_RING, ZenohBus
from gcs.local import free_port_base
from tests.security.helpers import CHAIN, POSITIONS, Inbox, raw_session

from .harness import swarm_config

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_items_carry_the_sender_and_contradictions_are_refused() -> None:
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(CHAIN, POSITIONS, zenoh_base=port, name="open")
    q: queue.Queue[tuple[Any, ...]] = queue.Queue()
    bus = ZenohBus(cfg, 0, q)
    box = Inbox(q, bus)
    peer = raw_session([cfg.uav(0).zenoh_listen])
    try:
        k = bus.keys
        time.sleep(0.5)  # a put right after opening can be lost; repeated below anyway
        bid = JoinRequest(t=1.0, uav=2, x=0.0, y=0.0)
        help_ = HelpRequest(r=1, req=1, src=1, dst=0, aim_x=0, aim_y=0, src_x=0, src_y=0)
        hold = Command(cmd="hold", t=time.time(), nonce="abc")
        for _ in range(3):
            peer.put(k.plan(1), encode(bid))  # UAV 2's request on UAV 1's key
            peer.put(k.state(1), encode(State(uav=2, t=time.time(), phase="ready")))
            peer.put(k.plan(2), encode(bid))
            peer.put(k.inbox(0, 1), encode(help_))
            peer.put(k.command("ops"), encode(hold))  # three puts, one nonce: taken once
            time.sleep(0.1)
        box.wait(lambda items: len([i for i in items if i[0] == "msg"]) >= 3, 10, "messages")
        box.wait(lambda items: len([i for i in items if i[0] == "bad"]) >= 2, 10, "refusals")
        box.pump(0.3)
        msgs = box.msgs()
        assert (bid, 2) in msgs and (help_, 1) in msgs and (hold, "gcs/ops") in msgs
        assert msgs.count((hold, "gcs/ops")) == 1
        assert all(m != bid or s == 2 for m, s in msgs)
        assert any("join names UAV 2 but came from UAV 1" in b for b in box.bad())
        assert any("state names UAV 2 but came from UAV 1" in b for b in box.bad())
        assert box.states == [] and bus.take_states() == []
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
        time.sleep(0.5)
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
        probe = encode(State(uav=1, t=1.0, phase="ready"))
        deadline = time.time() + 10
        while not bus.take_states():  # until the subscription has reached the peer
            assert time.time() < deadline, "no state arrived"
            peer.put(k.state(1), probe)
            time.sleep(0.1)
        time.sleep(0.3)
        bus.take_states()
        before = bus.states_heard().get(1, 0)
        n = STATE_RING + 200
        for i in range(n):
            peer.put(k.state(1), encode(State(uav=1, t=10.0 + i, phase="ready")))
        peer.put(k.summary(1), encode(State(uav=1, t=5.0, phase="ready")))  # older, last
        peer.put(k.summary(2), encode(State(uav=2, t=7.0, phase="ready")))
        time.sleep(1.5)
        got = {s.uav: s.t for s in bus.take_states()}
        assert got == {1: 10.0 + n - 1, 2: 7.0}
        decoded = bus.states_heard()[1] - before
        assert STATE_RING // 2 <= decoded <= STATE_RING + 1, decoded  # the ring's, + summary
        assert not [i for i in list(q.queue) if i[0] == "msg" and isinstance(i[1], State)]
    finally:
        peer.close()
        bus.close()

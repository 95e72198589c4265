"""The setpoint thread's fallback: a setpoint it cannot send holds the UAV and is published.

A real :class:`~agent.mavlink_link.MavlinkLink` to the MAVLink peer of
``link_peer`` (the autopilot's place); the failure is a non-finite hold
point, what a decision at 1e308 once fed the thread (issue 12, row 4).
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest

from agent.config import load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from agent.messages import Event
from agent.node import Node
from agent.protocol import Publish, SwarmProtocol
from gcs.local import free_port_base
from tests.conditions import wait_until

from .link_peer import Peer

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_a_failing_setpoint_holds_where_it_is_and_the_loop_publishes_an_event(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    sent: list[tuple[float, float]] = []
    real = link.setpoint

    def setpoint(lat: float, lon: float, *rest: Any) -> None:
        sent.append((lat, lon))
        real(lat, lon, *rest)

    monkeypatch.setattr(link, "setpoint", setpoint)
    cfg = load("config/demo.toml", ["mavlink.startup_timeout_s=8"])
    flight = Flight(cfg, 0, link)
    try:
        flight.connect()
        here = wait_until(flight.local, 5.0, what="a fix")
        assert flight.stream_fault() is None
        flight.hold_at = (math.nan, 0.0)
        flight.start_stream()  # (launch starts it after take-off)
        fault = wait_until(flight.stream_fault, 5.0, what="the stream's failure")
        why, n = fault
        assert "non-finite setpoint" in why and n >= 1
        assert flight.hold_at is not None and math.dist(flight.hold_at, here) < 1.0
        count = len(sent)
        wait_until(lambda: len(sent) >= count + 5, 5.0, what="setpoints after the fallback")
        assert flight.stream_fault() is None, "one failure, reported once"
        # the agent's loop turns it into an event for the ground station
        flight.hold_at = (math.inf, math.inf)
        wait_until(lambda: flight._stream_fault is not None, 5.0, what="a second failure")
        node = Node(cfg, 0)
        proto = SwarmProtocol(cfg, 0, now=time.time())
        out = node._stream_fault(proto, flight, time.time())  # (a part of the loop's _report)
        events = [a.msg for a in out if isinstance(a, Publish) and isinstance(a.msg, Event)]
        failed = [e for e in events if e.code == "setpoint_failed"]
        assert len(failed) == 1 and failed[0].level == "error" and failed[0].uav == 0
        assert node._stream_fault(proto, flight, time.time()) == []  # reported once
        assert "non-finite setpoint" in failed[0].text and "holding" in failed[0].text
    finally:
        flight.close()
        link.close()
        peer.close()

"""The MAVLink pump: one thread reads every link and runs every agent's periodic jobs."""

from __future__ import annotations

import threading
import time

import pytest

from agent.mavlink_link import MavlinkLink
from agent.pump import Pump
from gcs.local import free_port_base
from tests.agent.link_peer import Peer, wait_until


def test_jobs_of_one_period_share_the_passes_and_a_failing_one_stops_no_other() -> None:
    pump = Pump(name="test-pump")
    seen: dict[str, list[int]] = {"a": [], "b": [], "bad": []}

    def job(name: str) -> None:
        seen[name].append(pump.passes)
        if name == "bad":
            raise RuntimeError("an agent's bug")

    try:
        jobs = [pump.every(0.05, lambda n=n: job(n), n) for n in seen]  # type: ignore[misc]
        wait_until(lambda: len(seen["a"]) >= 10 and len(seen["b"]) >= 10, 5, "ten periods")
        common = set(seen["a"]) & set(seen["b"])
        assert len(common) >= 8, "one wake-up serves every job of a period"
        assert len(seen["bad"]) >= 8 and pump.failures["bad"] >= 8
        assert pump.alive
        pump.cancel(jobs[0])
        n = len(seen["a"])
        time.sleep(0.3)
        assert len(seen["a"]) == n, "a cancelled job is called no more"
        assert len(seen["b"]) > n
    finally:
        pump.close()
    assert not pump.alive


def test_a_job_may_cancel_itself() -> None:
    pump = Pump(name="test-pump")
    calls = []
    try:
        box: list[object] = []

        def once() -> None:
            calls.append(1)
            pump.cancel(box[0])  # type: ignore[arg-type]

        box.append(pump.every(0.02, once, "once"))
        wait_until(lambda: calls, 2, "the call")
        time.sleep(0.2)
        assert calls == [1] and pump.failures.total() == 0
    finally:
        pump.close()


def test_a_period_must_be_positive() -> None:
    pump = Pump(name="test-pump")
    try:
        for bad in (0.0, -1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="positive"):
                pump.every(bad, lambda: None, "bad")
    finally:
        pump.close()


@pytest.mark.live
def test_links_on_one_pump_are_all_read_by_one_thread() -> None:
    """A host's five links: one thread reads them all (three threads each, before)."""
    base = free_port_base(5)
    pump = Pump(name="test-pump")
    links = [MavlinkLink(f"udpin://127.0.0.1:{base + i}", i + 1, pump=pump) for i in range(5)]
    peers = [Peer(agent_port=base + i, sysid=i + 1) for i in range(5)]
    try:
        wait_until(
            lambda: all(ln.telemetry.position_t > 0 for ln in links), 10, "every link's reports"
        )
        assert sum(t.name == "test-pump" for t in threading.enumerate()) == 1
        assert not any(t.name.startswith("mavlink-") for t in threading.enumerate())
        for ln in links:
            assert ln.alive() and ln.stats["reader_late"] == 0
        links[2].close()  # one link leaves; the others are still read
        t = [ln.telemetry.position_t for ln in links]
        wait_until(
            lambda: all(links[i].telemetry.position_t > t[i] + 0.3 for i in (0, 1, 3, 4)),
            5,
            "the other links read on",
        )
    finally:
        for p in peers:
            p.close()
        for ln in links:
            ln.close()
        pump.close()

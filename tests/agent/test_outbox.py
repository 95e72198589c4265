"""The outbox: network jobs off the agent's loop, in order, bounded, alarms never dropped."""

from __future__ import annotations

import threading

import pytest

from agent.outbox import Outbox
from tests.conditions import wait_until

pytestmark = pytest.mark.timeout(30)


def stuck(outbox: Outbox) -> threading.Event:
    """Occupy the sender thread with a job that waits for the returned event (a congested link)."""
    release = threading.Event()
    started = threading.Event()

    def job() -> None:
        started.set()
        release.wait(10)

    outbox.put("stuck", job)
    assert started.wait(5)
    return release


def test_jobs_run_in_order_on_the_sender_thread_and_put_never_waits() -> None:
    out = Outbox("t")
    ran: list[tuple[int, str]] = []
    release = stuck(out)
    for i in range(5):  # the thread is stuck, yet each put returns
        out.put(f"job {i}", lambda i=i: ran.append((i, threading.current_thread().name)))
    assert out.pending() == 5 and ran == []
    assert out.stalled_s() > 0.0
    release.set()
    wait_until(lambda: len(ran) == 5, 5, what="the queued jobs run")
    assert [i for i, _ in ran] == [0, 1, 2, 3, 4]
    assert {name for _, name in ran} == {"outbox-t"}
    out.close()


def test_a_full_outbox_drops_the_oldest_droppable_job_and_never_an_alarm() -> None:
    out = Outbox("t", limit=3)
    ran: list[str] = []
    release = stuck(out)
    out.put("alarm 1", lambda: ran.append("alarm 1"), keep=True)
    for name in ("a", "b", "c", "d"):
        out.put(name, lambda name=name: ran.append(name))
    out.put("alarm 2", lambda: ran.append("alarm 2"), keep=True)  # past the limit: kept
    out.put("e", lambda: ran.append("e"))
    assert out.dropped == 3  # a, b, c gave way, oldest first
    release.set()
    wait_until(lambda: "e" in ran, 5, what="the queue drained")
    assert ran == ["alarm 1", "d", "alarm 2", "e"]
    out.close()


def test_an_outbox_full_of_alarms_drops_the_newcomer_that_may_be_lost() -> None:
    out = Outbox("t", limit=2)
    ran: list[str] = []
    release = stuck(out)
    for name in ("alarm 1", "alarm 2"):
        out.put(name, lambda name=name: ran.append(name), keep=True)
    out.put("bid", lambda: ran.append("bid"))
    assert out.dropped == 1
    release.set()
    wait_until(lambda: len(ran) == 2, 5, what="the alarms sent")
    assert ran == ["alarm 1", "alarm 2"]
    out.close()


def test_a_failing_job_is_counted_and_the_thread_goes_on() -> None:
    out = Outbox("t")
    ran: list[int] = []

    def broken() -> None:
        raise RuntimeError("the link said no")

    out.put("broken", broken)
    out.put("fine", lambda: ran.append(1))
    wait_until(lambda: ran == [1], 5, what="the job after the failure")
    assert out.failed == 1
    out.close()


def test_close_sends_what_waits_but_never_hangs_on_a_stuck_link() -> None:
    out = Outbox("t")
    ran: list[int] = []
    out.put("one", lambda: ran.append(1))
    out.close(drain_s=2.0)
    assert ran == [1]
    out.put("after close", lambda: ran.append(2))  # refused quietly, never run
    assert out.pending() == 0

    stuck_box = Outbox("s")
    release = stuck(stuck_box)
    stuck_box.put("never", lambda: ran.append(3))
    stuck_box.close(drain_s=0.2)  # returns although the link never frees
    assert stuck_box.pending() == 0
    release.set()
    assert 3 not in ran


def test_an_outbox_holds_at_least_one_job() -> None:
    with pytest.raises(ValueError, match="at least one job"):
        Outbox("t", limit=0)

"""The node's loop goes on while a planning job runs: ticks, the safety monitor, the state.

The real :meth:`agent.node.Node._loop` over fakes of its bus, link and flight
(they only record and answer), with the real protocol made to ask for one
planning job (:class:`~agent.protocol.Compute`) that keeps the CPU busy until
the test lets it end. Meanwhile the loop must keep ticking the protocol,
running the monitor and publishing the state; the result comes back into the
protocol with a clock read after the job ended.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from agent import node as node_module
from agent.messages import State
from agent.node import Node
from agent.protocol import Action, Compute, SwarmProtocol
from agent.safety import SafetyMonitor
from planner import Topology
from tests.conditions import wait_until

from .harness import into_formation, swarm_config


class Bus:
    """What the loop needs of the Zenoh bus; it records what is put."""

    def __init__(self) -> None:
        self.inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.states: list[float] = []
        self.lock = threading.Lock()

    def take_states(self) -> list[Any]:
        return []

    def publish(self, msg: Any, summary: bool = False) -> None:
        if isinstance(msg, State):
            with self.lock:
                self.states.append(time.time())

    def send(self, uav: int, msg: Any) -> None:
        pass

    def publish_soon(self, msg: Any) -> None:
        self.publish(msg)

    def serve_submissions(self, on: bool) -> None:
        pass

    def follow(self, peers: Any) -> None:
        pass


class Telemetry:
    battery = 0.9
    armed = True
    alt_rel = 20.0
    custom_mode = 0
    position_t = 0.0
    heartbeat_t = 0.0


class Link:
    telemetry = Telemetry()
    flavour = None
    clock_offset_s = 0.0

    def add_listener(self, f: Any) -> None:
        pass

    def clock(self) -> float:
        return time.time()

    def alive(self) -> bool:
        return True


class Flight:
    def __init__(self) -> None:
        self.connected = threading.Event()
        self.ready = threading.Event()
        self.failed: str | None = None
        self.fence = "uploaded"
        self.watch = None

    def connect(self) -> None:
        pass

    def fix(self) -> tuple[tuple[float, float], tuple[float, float], float]:
        return (0.0, 0.0), (0.0, 0.0), time.time()

    def clock_ok(self) -> tuple[bool, str]:
        return True, ""

    def taken_over(self) -> str | None:
        return None


def test_the_loop_ticks_watches_and_publishes_while_a_job_plans(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    release, started = threading.Event(), threading.Event()
    ticks: list[float] = []
    checks: list[float] = []
    results: list[tuple[int, object, float]] = []
    ended: list[float] = []

    def job() -> str:
        started.set()
        while not release.is_set():  # busy: the worker holds the interpreter as planning does
            sum(i * i for i in range(2000))
        ended.append(time.time())
        return "planned"

    class Proto(SwarmProtocol):
        asked = False

        def tick(self, now: float) -> list[Action]:
            ticks.append(now)
            if not self.asked:
                self.asked = True
                into_formation(self, now, self.view.cfg)  # watched from now on
                return [Compute(7, job)]
            return []

        def computed(self, token: int, result: object, now: float) -> list[Action]:
            results.append((token, result, now))
            return []

    class Monitor(SafetyMonitor):
        def check(self, *args: Any, **kw: Any) -> Any:
            checks.append(time.time())
            return super().check(*args, **kw)

    monkeypatch.setattr(node_module, "SwarmProtocol", Proto)
    monkeypatch.setattr(node_module, "SafetyMonitor", Monitor)
    cfg = swarm_config(Topology(range(2), [(0, 1)]), {0: (0.0, 0.0), 1: (40.0, 0.0)})
    n, bus = Node(cfg, 0, planner=ThreadPoolExecutor(1)), Bus()  # (the job is a closure)
    loop = threading.Thread(target=n._loop, args=(bus, Link(), Flight()), daemon=True)
    loop.start()
    try:
        wait_until(started.is_set, 10.0, what="the job started")
        t0 = time.time()
        tick_count, check_count, state_count = len(ticks), len(checks), len(bus.states)
        # a second of planning: the loop at 20 Hz ticks ~20 times, states go out every 0.2 s
        wait_until(lambda: time.time() - t0 >= 1.0, 5.0)
        assert not ended and not results, "the job is still running"
        assert len(ticks) - tick_count >= 10, f"{len(ticks) - tick_count} ticks while planning"
        assert len(checks) - check_count >= 10, "the safety monitor ran while planning"
        assert len(bus.states) - state_count >= 3, "the state went out while planning"
        gaps = [b - a for a, b in zip(ticks[tick_count:], ticks[tick_count + 1 :], strict=False)]
        assert max(gaps) < 0.5, f"the loop stalled {max(gaps):.2f} s"
        release.set()
        wait_until(lambda: results, 5.0, what="the result fed back")
        (token, result, now) = results[0]
        assert (token, result) == (7, "planned")
        assert now >= ended[0], "fed back with the clock read after the job ended"
    finally:
        release.set()
        n.stop()
        loop.join(5.0)
    assert not loop.is_alive()


def test_a_job_that_raises_comes_back_as_its_exception() -> None:
    cfg = swarm_config(Topology(range(2), [(0, 1)]), {0: (0.0, 0.0), 1: (40.0, 0.0)})
    n = Node(cfg, 0, planner=ThreadPoolExecutor(1))
    inbox: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
    n._inbox = inbox

    def boom() -> object:
        raise ValueError("no plan")

    n._compute(Compute(3, boom))
    kind, token, done = inbox.get(timeout=5.0)
    assert (kind, token) == ("computed", 3)
    got: list[object] = []

    class Proto:
        def computed(self, token: int, result: object, now: float) -> list[Action]:
            got.append(result)
            return []

    n._handle(Proto(), (kind, token, done), 1.0)  # type: ignore[arg-type]
    assert len(got) == 1 and isinstance(got[0], ValueError) and str(got[0]) == "no plan"


def test_a_cancelled_job_is_an_event_not_a_crash() -> None:
    from concurrent.futures import Future

    from agent.messages import Event
    from agent.protocol import Publish

    cfg = swarm_config(Topology(range(2), [(0, 1)]), {0: (0.0, 0.0), 1: (40.0, 0.0)})
    n = Node(cfg, 0, planner=ThreadPoolExecutor(1))
    done: Future[object] = Future()
    done.cancel()
    out = n._handle(SwarmProtocol(cfg, 0, now=0.0), ("computed", 5, done), 1.0)
    assert len(out) == 1 and isinstance(out[0], Publish) and isinstance(out[0].msg, Event)

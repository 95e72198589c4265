"""Planning jobs run in a worker process: the same plan as in the agent, failures come back."""

from __future__ import annotations

import os
import signal
from typing import Any

import pytest

from agent.planning import Planner
from agent.protocol.motions import MoveJob
from tests.agent.harness import Harness, swarm_config
from tests.planner.swarms import random_swarm

pytestmark = pytest.mark.live  # (a real worker process)


def _jobs(k: int) -> list[MoveJob]:
    """The planning jobs of two rounds of a K-UAV swarm, the second blending in flight."""
    from tests.agent import harness

    jobs: list[MoveJob] = []
    real = harness._run

    def grab(job: Any) -> object:
        if isinstance(job, MoveJob):
            jobs.append(job)
        return real(job)

    harness._run = grab
    try:
        topo, pos = random_swarm(k, 1)
        h = Harness(swarm_config(topo, pos, v_max=8.0, a_max=2.0, blend=True), seed=1, fly=True)
        h.submit(300.0, 40.0)
        h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=20)
        first = h.now
        while h.now < first + 3.0:
            h.step()
        h.submit(200.0, -100.0)
        h.run_until(lambda: len(h.decisions) >= 2 and h.decisions[-1].outcome == "committed", 20)
    finally:
        harness._run = real
    return jobs


def _pid() -> int:
    return os.getpid()


def _boom() -> None:
    raise ValueError("no plan")


def test_a_plan_made_in_the_worker_is_the_plan_made_in_the_agent() -> None:
    jobs = _jobs(12)
    assert len(jobs) >= 2 and jobs[-1].blend
    planner = Planner("test")
    try:
        planner.warm()
        assert planner.submit(_pid).result(timeout=10) != os.getpid(), "another process"
        for job in jobs:
            assert planner.submit(job).result(timeout=60) == job()
        with pytest.raises(ValueError, match="no plan"):
            planner.submit(_boom).result(timeout=10)
    finally:
        planner.close()


def test_a_worker_that_dies_is_replaced_and_its_job_fails() -> None:
    planner = Planner("test")
    try:
        pid = planner.submit(_pid).result(timeout=60)
        os.kill(pid, signal.SIGKILL)
        lost = planner.submit(_pid)  # (it may go to the dying worker: then it fails)
        try:
            lost.result(timeout=30)
        except Exception as e:  # BrokenProcessPool: the protocol's planning failure
            assert "terminated" in str(e) or "broken" in str(e).lower(), e
        again = planner.submit(_pid).result(timeout=60)
        assert again not in (pid, os.getpid())
        assert planner.restarts == 1
    finally:
        planner.close()
    with pytest.raises(RuntimeError, match="closed"):
        planner.submit(_pid).result(timeout=1)  # (a closed planner's job fails; it never raises)
    planner.warm()  # (logged, not raised)

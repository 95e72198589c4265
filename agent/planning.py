"""The protocol's planning jobs, run in a worker process: planning never holds the loop's GIL.

A coordinator's planning job (:class:`~agent.protocol.Compute`: a
:class:`~agent.protocol.motions.MoveJob`, the blend search of a new plan)
is tens to hundreds of milliseconds of numpy at K = 50. On a worker thread it
shared the interpreter with the agent's loop and its MAVLink pump: every
syscall of theirs gave up the GIL and waited behind the planning to take it
back, and in a process hosting 13 agents one plan stalled them all for 0.7 s
(PX4's offboard-loss failsafe took the vehicles). A :class:`Planner` runs the
jobs in one worker process of its own (``forkserver``: the worker is forked
from a clean single-threaded server, never from the agent's threads), warmed
up when the agent starts, so the first round pays no start-up. A job is a
frozen, picklable value (about 20 kB at K = 50, under 1 ms to send); its
result or exception comes back through the future. A worker that dies is
replaced on the next job; the job it held fails with the reason, which the
protocol takes as a planning failure.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = ["PRELOAD", "Planner"]

log = logging.getLogger("tpmp.agent")

PRELOAD = ["agent.protocol.motions", "planner.blend", "planner.tp3"]
"""Modules the worker imports before its first job (what a plan runs)."""


def _ready() -> bool:
    """The warm-up job: the worker is up, its modules imported."""
    return True


class Planner:
    """One worker process for planning jobs, shared by every agent that is given it."""

    def __init__(self, name: str = "planner") -> None:
        self.name = name
        self.restarts = 0
        """Workers replaced after one died."""
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._closed:
                raise RuntimeError(f"{self.name} is closed")
            if self._pool is None:
                ctx = multiprocessing.get_context("forkserver")
                ctx.set_forkserver_preload(PRELOAD)
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
            return self._pool

    def warm(self) -> None:
        """Start the worker now (it imports :data:`PRELOAD`), so the first plan waits for none;
        a failure is logged (the first plan tries again)."""
        try:
            self.submit(_ready)
        except Exception as e:  # (closed, or no process to be had): planning will say so
            log.warning("%s: the planning worker did not start: %s", self.name, e)

    def submit(self, job: Callable[[], Any]) -> Future[Any]:
        """Run ``job()`` in the worker; its result or exception comes back in the future.

        Never raises: a closed planner, or a worker that cannot be had, is the future's
        exception (the protocol takes it as a planning failure).
        """
        try:
            pool = self._executor()
            try:
                return pool.submit(job)
            except BrokenProcessPool:
                with self._lock:
                    if self._pool is pool:  # (another caller may have replaced it already)
                        self._pool = None
                        self.restarts += 1
                log.warning("%s: the planning worker died; starting another", self.name)
                return self._executor().submit(job)
        except Exception as e:
            failed: Future[Any] = Future()
            failed.set_exception(e)
            return failed

    def close(self) -> None:
        """Stop the worker (a job still running is abandoned)."""
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

"""Puts off the agent's loop: a bounded queue of network jobs that one sender thread runs.

A Zenoh put with congestion control ``BLOCK`` waits while the link it goes
out on is congested, until Zenoh gives the link up
(``transport/link/tx/queue/congestion_control/block/wait_before_close``,
5 s by default). The agent's loop must never wait with it: while it waits,
nothing reads the neighbours' states or the safety monitor, and the
autopilot flies the last leg on. So :class:`Outbox` takes each job at once
and one thread carries them out, in order. The queue is bounded: when it is
full, the oldest job that may be lost is dropped (protocol messages are
repeated: bids, requests and decisions every ``retransmit_s``) and counted;
a job marked ``keep`` (an alarm) is never dropped.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["OUTBOX_LIMIT", "Outbox"]

log = logging.getLogger("tpmp.zenoh")

OUTBOX_LIMIT = 256
"""Jobs waiting at most (alarms excepted); past it the oldest droppable one goes."""

DROP_REPORT_S = 1.0
"""Dropped jobs are logged at most this often, with their count."""


@dataclass(frozen=True, slots=True)
class _Job:
    what: str
    run: Callable[[], None]
    keep: bool
    queued_at: float
    """When it was queued (``time.monotonic``): its wait is logged at debug level."""


class Outbox:
    """A FIFO of network jobs drained by one daemon thread, so the caller never waits.

    Examples
    --------
    >>> out = Outbox("demo")
    >>> sent = []
    >>> out.put("hello", lambda: sent.append(1))
    >>> out.close(drain_s=1.0)
    >>> sent, out.dropped
    ([1], 0)
    """

    def __init__(self, name: str, limit: int = OUTBOX_LIMIT) -> None:
        if limit < 1:
            raise ValueError(f"an outbox holds at least one job, not {limit}")
        self.limit = limit
        self.dropped = 0
        """Jobs dropped so far because the queue was full."""
        self.failed = 0
        """Jobs that raised (logged; the thread goes on)."""
        self._jobs: collections.deque[_Job] = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self._busy_since: float | None = None
        self._unreported = 0
        self._reported_at = -float("inf")
        self._thread = threading.Thread(target=self._run, name=f"outbox-{name}", daemon=True)
        self._thread.start()

    def put(self, what: str, job: Callable[[], None], *, keep: bool = False) -> None:
        """Queue ``job`` (``what`` names it in logs); returns at once, never blocks on the network.

        ``keep``: never dropped, even past the limit (alarms).
        """
        with self._cond:
            if self._closing:
                log.debug("outbox closed: %s not sent", what)
                return
            if not keep and len(self._jobs) >= self.limit:
                victim = next((j for j in self._jobs if not j.keep), None)
                if victim is None:
                    self._count_drop(what)  # the queue is all alarms: this one gives way
                    return
                self._jobs.remove(victim)
                self._count_drop(victim.what)
            self._jobs.append(_Job(what, job, keep, time.monotonic()))
            self._cond.notify()

    def pending(self) -> int:
        """Jobs waiting, the one running not included."""
        with self._cond:
            return len(self._jobs)

    def stalled_s(self, now: float | None = None) -> float:
        """How long the running job has been running (0 when idle): a congested link shows here."""
        since = self._busy_since
        return 0.0 if since is None else max(0.0, (now or time.monotonic()) - since)

    def close(self, drain_s: float = 1.0) -> None:
        """Stop taking jobs; run what waits for up to ``drain_s``, then leave the rest."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout=drain_s)
        with self._cond:
            left = len(self._jobs)
            self._jobs.clear()
        if left:
            log.warning("outbox: %d puts not sent at close (the link is congested)", left)

    def _count_drop(self, what: str) -> None:
        """Count a dropped job; log the count at most every :data:`DROP_REPORT_S` (lock held)."""
        self.dropped += 1
        self._unreported += 1
        now = time.monotonic()
        if now - self._reported_at >= DROP_REPORT_S:
            log.warning(
                "outbox full (%d waiting, the link is congested): dropped %d puts, the last %s",
                len(self._jobs),
                self._unreported,
                what,
            )
            self._reported_at, self._unreported = now, 0

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._jobs and not self._closing:
                    self._cond.wait()
                if not self._jobs:
                    return
                job = self._jobs.popleft()
                self._busy_since = start = time.monotonic()
            try:
                job.run()
            except Exception:  # a failed put must not end the sender
                self.failed += 1
                log.exception("outbox: %s failed", job.what)
            finally:
                self._busy_since = None
            if log.isEnabledFor(logging.DEBUG):  # where a round's latency goes (docs/results.md)
                log.debug(
                    "outbox: %s waited %.1f ms, ran %.1f ms",
                    job.what,
                    (start - job.queued_at) * 1e3,
                    (time.monotonic() - start) * 1e3,
                )

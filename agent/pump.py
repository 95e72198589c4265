"""One thread for a process's MAVLink I/O: every link's reading, housekeeping and setpoints.

An agent used to run three threads of its own beside its loop: the MAVLink
reader, the link's housekeeping (heartbeat, stream requests) and the
setpoint stream. Each woke 10–50 times a second, and in processes hosting
many agents (:mod:`agent.host`) those threads contended for one GIL: 262
threads and 19,000 wake-ups a second at K = 50 in four processes, and
setpoints slipping under 18 Hz. A :class:`Pump` does all three for every
link and flight it is given, on one thread: it polls every link's
descriptor at once, runs the periodic jobs on a common grid (every agent's
setpoint of a period in one pass), and sleeps in between. A lone agent has
a pump of its own; a host gives its agents one for reading and another for
the setpoints, so that reading never delays them.

What it runs must be quick and must not wait for the autopilot: decoding,
the listeners (the take-over watch, the state push), a setpoint, a
heartbeat. Commands that wait for an acknowledgement run on their callers'
threads (the node loop, start-up), and the pump reads the answer for them.
Each call is guarded: whatever one link or job raises is logged and
counted, and the pump goes on with the others, so one agent's fault does not
silence the rest. Due periodic jobs run before reading, so a flood of bytes
on one link cannot hold up the setpoints: a read takes at most
:data:`~agent.transports.MAX_DATAGRAMS` datagrams per link per pass.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from agent.logs import agent_of_thread, bind_agent

__all__ = ["LOOK_S", "READER_LATE_S", "Job", "Pump", "Readable"]

log = logging.getLogger("tpmp.mavlink")

LOOK_S = 0.1
"""The pump looks at every link at least this often, bytes or not (its longest poll)."""

READER_LATE_S = 0.1
"""A look this much past :data:`LOOK_S` since the last is late (``stats["reader_late"]``)."""


class Readable(Protocol):
    """What the pump reads: a MAVLink link (:class:`~agent.inbound.Inbound`)."""

    def fileno(self) -> int | None:
        """The descriptor to poll; None while there is none (a TCP link reconnecting)."""
        ...

    looked_at: float
    """When the link had last seen all there was (set by the pump when nothing waits, and by
    the link once a look's bytes are decoded)."""
    handling: bool
    """Whether bytes wait for the link, taken or about to be (set by the pump and the link)."""

    def look(self) -> None:
        """Take and decode what waits (or, unpollable, try to: a TCP link reconnecting)."""
        ...

    def late(self, late_s: float) -> None:
        """The pump looked ``late_s`` past its longest poll: the process is overloaded."""
        ...


@dataclass(eq=False)
class Job:
    """A periodic call on the pump's thread, due every ``period_s`` on a grid shared by
    every job of that period (so one wake-up serves all the agents' setpoints)."""

    period_s: float
    fn: Callable[[], None]
    name: str
    due: float = 0.0
    owner: int | None = None
    """The agent whose thread asked for it: its log records are that agent's."""


class Pump:
    """Reads links and runs periodic jobs on one thread, started with the first of either."""

    def __init__(self, name: str = "pump", clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self.clock = clock
        self.passes = 0
        """Passes run (each a poll and what it found due or readable)."""
        self.failures: Counter[str] = Counter()
        """Calls that raised, by job name (a link's read: ``"a link's read"``)."""
        self._links: dict[Readable, int | None] = {}
        """Each link read, with the agent it works for (:func:`agent.logs.bind_agent`)."""
        self._jobs: list[Job] = []
        self._lock = threading.RLock()
        """Held for a whole pass (never while polling): a link or job removed is not in use."""
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._poller = select.poll()  # (not select(): a host's descriptors pass 1024)
        self._poller.register(self._wake_r, select.POLLIN)
        self._polled: set[int] = set()
        self.looked_at = clock()
        """When the last pass began looking (after its poll)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- what it runs ------------------------------------------------------------------------

    def add_link(self, link: Readable) -> None:
        """Read ``link`` from now on."""
        with self._lock:
            self._links[link] = agent_of_thread()
        self._start()

    def remove_link(self, link: Readable) -> None:
        """Read ``link`` no more; on return the pump is not reading it (unless this is the pump's
        own thread, inside that link's read)."""
        self._wake()
        with self._lock:
            self._links.pop(link, None)

    def every(self, period_s: float, fn: Callable[[], None], name: str) -> Job:
        """Call ``fn()`` every ``period_s`` on the pump's thread, from the next grid instant."""
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"a job's period must be a positive number of seconds: {period_s}")
        job = Job(period_s, fn, name, self._grid(self.clock(), period_s), agent_of_thread())
        with self._lock:
            self._jobs.append(job)
        self._start()
        self._wake()
        return job

    def cancel(self, job: Job) -> None:
        """Stop calling ``job``; on return it is not running (unless called from inside it)."""
        self._wake()
        with self._lock, contextlib.suppress(ValueError):
            self._jobs.remove(job)

    def close(self) -> None:
        """Stop the thread (what it reads and runs is its owners' to close)."""
        self._stop.set()
        self._wake()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=2.0)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    @property
    def alive(self) -> bool:
        """Whether the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    # -- the thread ----------------------------------------------------------------------------

    @staticmethod
    def _grid(now: float, period_s: float) -> float:
        return (math.floor(now / period_s) + 1) * period_s

    def _start(self) -> None:
        with self._lock:
            if self._thread is None and not self._stop.is_set():
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()

    def _wake(self) -> None:
        with contextlib.suppress(OSError):  # (full: a wake-up is already pending; closed: done)
            os.write(self._wake_w, b"w")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._pass()
            except Exception:  # the pump's own fault: logged, and the pump goes on
                log.exception("the MAVLink pump's pass failed")
                time.sleep(0.01)

    def _pass(self) -> None:
        with self._lock:
            watched = [(link, owner, link.fileno()) for link, owner in self._links.items()]
            due = min((j.due for j in self._jobs), default=math.inf)
        fds = {fd for _, _, fd in watched if fd is not None}
        if fds != self._polled:  # (a link came, went, or reconnected)
            for old in self._polled - fds:
                self._poller.unregister(old)
            for new in fds - self._polled:
                self._poller.register(new, select.POLLIN)
            self._polled = fds
        timeout_s = min(max(0.0, due - self.clock()), LOOK_S)
        try:
            ready = {fd for fd, _ in self._poller.poll(timeout_s * 1000.0)}
        except InterruptedError:
            ready = set()
        if self._wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 4096)
        self.passes += 1
        with self._lock:
            now = self.clock()
            late = now - self.looked_at - LOOK_S  # past its longest poll: scheduling, handling
            self.looked_at = now
            for job in list(self._jobs):
                if now >= job.due and job in self._jobs:
                    # the next instant of its grid: a late pass skips instants, never bursts
                    job.due = self._grid(now, job.period_s)
                    self._call(job.name, job.fn, job.owner)
            reading: list[tuple[Readable, int | None]] = []
            for link, owner, fd in watched:
                if link not in self._links:  # (removed by a job or a listener meanwhile)
                    continue
                if late > READER_LATE_S:
                    self._call("a link's lateness", lambda: link.late(late), owner)  # noqa: B023
                if fd is None or fd in ready:
                    link.handling = True  # (before the others' reads: it waits meanwhile)
                    reading.append((link, owner))
                else:
                    link.looked_at, link.handling = now, False
            for link, owner in reading:
                if link in self._links:
                    self._call("a link's read", link.look, owner)
            bind_agent(None)

    def _call(self, name: str, fn: Callable[[], None], owner: int | None) -> None:
        bind_agent(owner)  # (what it logs is its agent's)
        try:
            fn()
        except Exception:  # one link's or agent's fault must not stop the others'
            self.failures[name] += 1
            n = self.failures[name]
            if n & (n - 1) == 0:  # the 1st, 2nd, 4th ...
                log.exception("MAVLink pump: %s failed (%d times)", name, n)

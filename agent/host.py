"""Several agents in one process, for simulation: a loop thread per :class:`~agent.node.Node`.

``tpmp agent --config F --id 0 --id 1 …`` (or ``--ids 0-9``) runs here. Each
UAV keeps everything a lone agent has — its own protocol, flight layer,
MAVLink link and Zenoh session — and runs :meth:`Node.run` on its own
thread, so the swarm on the wire is the same swarm; only the operating
system's process boundary is gone. A real airframe still runs one agent per
companion computer: hosting is for swarms larger than a simulation machine
can carry as one process per agent.

Isolation. An agent that raises or returns a non-zero status is logged with
its UAV id and reported as that agent's :class:`~agent.messages.Event`
(``agent_crashed`` / ``agent_exited``) on its own events key — through a
short-lived Zenoh session on the dead agent's own endpoint and with its own
identity (so the sender checks and, with TLS, the access rules hold as for
any of its events), which the ground station redials — and the others keep
flying. :meth:`Host.stop` (SIGINT/SIGTERM in the CLI) stops them all;
:meth:`Host.run` returns the worst status (the highest; a crash is
:data:`CRASHED`).

What is process-global, and what was done about it:

* signal handlers: only the CLI's main thread installs them, once, for all;
* logging: one root logger; :mod:`agent.logs` stamps each record with the
  agent of the thread that wrote it (threads an agent starts inherit it);
* MAVLink I/O: one :class:`~agent.pump.Pump` thread reads every agent's link,
  another streams every agent's setpoints (three threads per agent before); what
  it runs for an agent logs as that agent's, and an exception in one agent's
  read or setpoint is logged and counted, never the others' end; the GIL's
  switch interval is shortened while hosting (:data:`SWITCH_INTERVAL_S`);
* uncaught exceptions in an agent's helper threads (start-up, launch, the
  planning worker): :func:`threading.excepthook` logs them, named by agent;
* pymavlink: the agent builds its own ``MAVLink`` codec per link from the
  fixed ``dialects.v20`` module, never :mod:`pymavlink.mavutil`, so the
  ``MAVLINK20``/``MAVLINK_DIALECT`` environment reads and ``set_dialect``
  globals are not involved;
* file descriptors: a process hosting K agents holds about K² Zenoh
  sockets, past select()'s 1024, so the MAVLink transports poll instead;
* Zenoh: one runtime per process shared by the sessions (each session keeps
  its own endpoint, subscribers and liveliness token); a fault of the
  runtime itself would take every hosted agent down — a limit of hosting.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import zenoh

from agent.config import SwarmConfig
from agent.errors import LinkError
from agent.keys import Keys
from agent.logs import agent_of_thread, bind_agent, inherit_agent_threads
from agent.messages import Event, encode
from agent.planning import Planner
from agent.pump import Pump
from agent.zenoh_bus import key_of, zenoh_config

__all__ = ["CRASHED", "HOSTED_ENDS", "Host", "Outcome", "parse_ids", "report_event"]

log = logging.getLogger("tpmp.host")

CRASHED = 70
"""The status of an agent whose :meth:`Node.run` raised (``EX_SOFTWARE``)."""

HOSTED_ENDS = ("agent_crashed", "agent_exited")
"""Event codes of a hosted agent that ended while its process lives on."""

MAX_HOSTED = 256
"""At most this many agents in one process (a bound on a CLI argument)."""

SWITCH_INTERVAL_S = 0.001
"""The GIL's switch interval while hosting (Python's default is 5 ms).

Every syscall the pump makes (a poll, a read per link, a setpoint per flight)
gives up the GIL and waits to take it back; while other agents compute (a
decision's check, at K = 50), each wait lasts up to a switch interval per
busy thread, so one pass over 13 links took 0.6 s at the default. A shorter
interval makes the computing threads hand over sooner.
"""

REPORT_WAIT_S = 15.0
"""How long the failure report waits for a ground station to (re)connect before it publishes.

The ground station dials the dead agent's endpoint again on Zenoh's connect
retry (1 s, doubling to at most 4 s by default), so a few rounds of it.
"""

GROUND_PROBE = "ground"
"""The leaf under the dead agent's events key that only a whole-swarm subscriber matches.

Agents subscribe to ``uav/*/events`` and a ground station (or a recorder) to
``tpmp/<swarm>/**``: a publisher on ``uav/<id>/events/ground`` matches the
ground station alone, so its matching status says that the ground station,
not merely some agent, hears us. Nothing is ever put on it.
"""


class Runnable(Protocol):
    """What the host needs of an agent: :class:`agent.node.Node`'s surface."""

    def run(self) -> int: ...

    def stop(self) -> None: ...


NodeFactory = Callable[[SwarmConfig, int, bool], Runnable]


def parse_ids(ids: list[int], ranges: list[str]) -> list[int]:
    """The UAV ids of ``--id N`` (repeated) and ``--ids A-B`` / ``--ids A,B,C``, in order.

    :class:`ValueError` names a malformed range, a negative id, a duplicate or
    more than :data:`MAX_HOSTED` ids.
    """
    out = list(ids)
    for text in ranges:
        for part in text.split(","):
            a, sep, b = part.strip().partition("-")
            try:
                lo, hi = int(a), int(b) if sep else int(a)
            except ValueError:
                raise ValueError(f"--ids {text!r}: expected A-B or A,B,C (ids)") from None
            if hi < lo:
                raise ValueError(f"--ids {text!r}: the range {lo}-{hi} is empty")
            if hi - lo >= MAX_HOSTED:
                raise ValueError(f"--ids {text!r}: more than {MAX_HOSTED} ids")
            out.extend(range(lo, hi + 1))
    if not out:
        raise ValueError("give at least one --id or --ids")
    if any(u < 0 for u in out):
        raise ValueError(f"UAV ids are not negative: {min(out)}")
    dup = sorted({u for u in out if out.count(u) > 1})
    if dup:
        raise ValueError(f"UAV id(s) given twice: {', '.join(map(str, dup))}")
    if len(out) > MAX_HOSTED:
        raise ValueError(f"at most {MAX_HOSTED} agents in one process, got {len(out)}")
    return out


@dataclass(frozen=True, slots=True)
class Outcome:
    """How one hosted agent ended."""

    uav: int
    status: int
    error: str = ""
    """The exception, if :meth:`Node.run` raised."""


class Host:
    """Runs the agents of ``ids`` side by side until :meth:`stop` or until all have ended."""

    def __init__(
        self,
        cfg: SwarmConfig,
        ids: list[int],
        *,
        join: bool = False,
        node_factory: NodeFactory | None = None,
        report: bool = True,
    ) -> None:
        self.cfg = cfg
        self.ids = list(ids)
        self.join = join
        self.report = report
        self.pump = Pump(name="mavlink-pump")
        """The one thread that reads every hosted link (and runs their housekeeping)."""
        self.setpoints = Pump(name="setpoints")
        """The one thread that streams every hosted flight's setpoints: reading never delays
        them (a late pass of a shared reader put 7 vehicles 0.3 s behind their plan)."""
        self.planner = Planner("the host's planner")
        """The one worker process that plans for every hosted agent (one coordinates)."""
        self._factory = node_factory or self._real_node
        self._nodes: dict[int, Runnable] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self.outcomes: dict[int, Outcome] = {}

    def _real_node(self, cfg: SwarmConfig, uav: int, join: bool) -> Runnable:
        from agent.node import Node

        return Node(
            cfg, uav, join=join, pump=self.pump, setpoints=self.setpoints, planner=self.planner
        )

    def stop(self) -> None:
        """Ask every agent to finish (safe from a signal handler)."""
        self._stopping.set()
        with self._lock:
            nodes = list(self._nodes.values())
        for n in nodes:
            n.stop()

    def run(self) -> int:
        """Start one thread per agent, wait for all; the worst exit status."""
        inherit_agent_threads()
        previous_switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        previous_hook = threading.excepthook
        threading.excepthook = _log_thread_crash
        threads = []
        try:
            for uav in self.ids:
                t = threading.Thread(target=self._run_one, args=(uav,), name=f"agent-{uav}")
                bind_agent(uav, t)
                t.start()
                threads.append(t)
            log.info("hosting %d agents: UAVs %s", len(self.ids), _span(self.ids))
            for t in threads:
                while t.is_alive():
                    t.join(timeout=0.5)  # short waits: the main thread keeps taking signals
        finally:
            threading.excepthook = previous_hook
            sys.setswitchinterval(previous_switch)
            if not any(t.is_alive() for t in threads):
                self.pump.close()  # (every link has left it)
                self.setpoints.close()
                self.planner.close()
        worst = max((o.status for o in self.outcomes.values()), default=0)
        failed = sorted(u for u, o in self.outcomes.items() if o.status != 0)
        if failed:
            log.warning("agents that ended with an error: UAVs %s", _span(failed))
        return worst

    def _run_one(self, uav: int) -> None:
        error = ""
        try:
            node = self._factory(self.cfg, uav, self.join)
            with self._lock:
                self._nodes[uav] = node
            if self._stopping.is_set():
                node.stop()
            status = node.run()
        except Exception as e:  # one agent's bug must not take the others down
            log.exception("UAV %d: the agent crashed", uav)
            status, error = CRASHED, f"{type(e).__name__}: {e}"
        self.outcomes[uav] = Outcome(uav, status, error)
        if status == 0:
            log.info("UAV %d: the agent ended", uav)
            return
        log.error("UAV %d: the agent ended with status %d; the others fly on", uav, status)
        if self.report and not self._stopping.is_set():
            if error:
                event = Event(
                    t=time.time(),
                    code="agent_crashed",
                    text=f"UAV {uav}: the agent crashed: {error}"[:500],
                    uav=uav,
                    level="error",
                )
            else:
                event = Event(
                    t=time.time(),
                    code="agent_exited",
                    text=f"UAV {uav}: the agent exited with status {status}",
                    uav=uav,
                    level="error",
                )
            report_event(self.cfg, uav, event, stop=self._stopping)


def report_event(
    cfg: SwarmConfig, uav: int, event: Event, *, stop: threading.Event | None = None
) -> bool:
    """Publish a dead agent's ``event`` from its own Zenoh endpoint; False if that failed.

    The agent's session is closed by then. A session on its endpoint, under
    its identity, is one the ground station redials; the put waits until the
    ground station's subscriber matches (:data:`GROUND_PROBE`) — the agents
    that the new session dials itself match within milliseconds, long before
    the ground station is back — for up to :data:`REPORT_WAIT_S` (or until
    ``stop``), then goes out reliably; closing the session flushes it.
    """
    keys = Keys(cfg.name)
    key, _ = key_of(keys, event, uav)  # the dead agent's own key
    try:
        session = zenoh.open(zenoh_config(cfg, uav))
    except (zenoh.ZError, LinkError) as e:
        log.warning("UAV %d: cannot report %s: %s", uav, event.code, e)
        return False
    try:
        probe = session.declare_publisher(f"{key}/{GROUND_PROBE}")
        pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        deadline, waiter = time.monotonic() + REPORT_WAIT_S, stop or threading.Event()
        heard = _matching(probe)
        while not heard and time.monotonic() < deadline and not waiter.wait(0.05):
            heard = _matching(probe)
        pub.put(encode(event))
        if heard:
            log.info("UAV %d: %s reported to the ground station", uav, event.code)
        else:
            log.warning(
                "UAV %d: %s published, but no ground station was connected within %g s",
                uav,
                event.code,
                REPORT_WAIT_S,
            )
        return True
    except zenoh.ZError as e:
        log.warning("UAV %d: cannot report %s: %s", uav, event.code, e)
        return False
    finally:
        session.close()  # type: ignore[no-untyped-call]  # drains what is queued


def _matching(pub: zenoh.Publisher) -> bool:
    """Whether a subscriber (the ground station's) matches ``pub``'s key yet."""
    status: object = pub.matching_status  # a MatchingStatus at run time, a bool in the stubs
    return bool(getattr(status, "matching", status))


def _log_thread_crash(args: threading.ExceptHookArgs) -> None:
    """An uncaught exception in any thread: logged (named by agent by :mod:`agent.logs`)."""
    name = args.thread.name if args.thread is not None else "?"
    uav = agent_of_thread(args.thread) if args.thread is not None else None
    log.error(
        "thread %s%s died",
        name,
        f" of UAV {uav}" if uav is not None else "",
        exc_info=(args.exc_type, args.exc_value, args.exc_traceback),  # type: ignore[arg-type]
    )


def _span(ids: list[int]) -> str:
    """``0-4, 7, 9-10``: ids as ranges, for a log line."""
    out: list[str] = []
    ids = sorted(ids)
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ", ".join(out)

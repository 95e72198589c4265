"""A whole swarm on this machine: one `tpmp sitl`, one `tpmp agent` per UAV, ground truth.

Used by ``tpmp demo`` and by the system tests. With ``per_process`` > 1 the
agents are hosted in groups (``tpmp agent --ids A-B``, :mod:`agent.host`):
fewer Python processes for a swarm larger than the machine carries one
process per agent; :func:`agents_per_process` is the rule the demo uses. Every child runs in its own
process group and is stopped (SIGTERM, then SIGKILL) on exit, whatever
happened, so nothing is left behind. Ground truth is read from the mock's
observer ports — the vehicles' own GLOBAL_POSITION_INT — never from the agents.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from agent.config import Origin
from agent.geo import to_local
from experiments.scenario import Scenario, UavSpec
from experiments.swarmfiles import SwarmFiles, write_swarm_files
from gcs.session import SwarmInfo

__all__ = [
    "AGENTS_PER_CORE",
    "ROUTER_ABOVE",
    "GroundTruth",
    "LocalSwarm",
    "agents_per_process",
    "free_port_base",
    "wait_listening",
]

AGENTS_PER_CORE = 5
"""One process per agent up to this many agents per core; more are hosted in groups."""
PROCESSES_PER_CORE = 2
"""With hosting, about this many agent processes per core (each one GIL)."""


def agents_per_process(k: int, cores: int | None = None) -> int:
    """How many of ``k`` agents to host per process on a machine with ``cores`` cores.

    1 (a process each, as deployed) while ``k`` ≤ :data:`AGENTS_PER_CORE` per
    core; above it, groups sized so that there are about
    :data:`PROCESSES_PER_CORE` agent processes per core (see docs/results.md
    for the measurements behind both numbers).
    """
    cores = max(1, cores if cores is not None else (os.cpu_count() or 1))
    if k <= AGENTS_PER_CORE * cores:
        return 1
    return math.ceil(k / (PROCESSES_PER_CORE * cores))


ROUTER_ABOVE = 10
"""Swarms larger than this meet through a Zenoh router (``tpmp router``) in the demo.

The peer mesh (K² links) loses most samples at K = 50, 50 clients of one router
did not (``docs/results.md``, "K = 50 through a router", which also has K = 100);
and at K = 25 a hovering agent costs 3.9 % of a core in the mesh, 2.2 % as a
client of the router (4 % of a core), where the mock and the agents are what a
small machine runs out of ("Cheaper moving agents"). The default demo (10 UAVs)
stays a mesh, as deployed.
"""


def wait_listening(
    port: int, proc: subprocess.Popen[bytes], timeout_s: float = 30.0, host: str = "127.0.0.1"
) -> None:
    """Wait until ``proc`` accepts TCP connections on ``port``; RuntimeError if it ends first."""
    deadline = time.time() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"the process meant to listen on {port} exited ({proc.returncode})")
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
                return
        if time.time() > deadline:
            raise RuntimeError(f"nothing listens on {host}:{port} after {timeout_s:g} s")
        time.sleep(0.05)


def _ephemeral_range() -> tuple[int, int]:
    """The ports the kernel hands out to outgoing connections (Linux's file; else IANA's)."""
    try:
        text = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text()
        lo, hi = (int(v) for v in text.split())
    except (OSError, ValueError):
        return 49152, 65535
    return lo, hi


_HANDED_OUT: collections.deque[range] = collections.deque(maxlen=256)
"""The ranges this process handed out lately: free when drawn, but bound only later."""
_HANDED_LOCK = threading.Lock()


def free_port_base(n: int, kind: int = socket.SOCK_DGRAM) -> int:
    """A port p such that p .. p+n-1 are free on 127.0.0.1 right now (UDP or TCP).

    Chosen below the kernel's ephemeral range where there is room: a port in
    it that is free now may be taken by any outgoing connection before the
    process meant to listen there starts (a swarm's reserve agent, started
    minutes later, found its Zenoh port taken by a peer's connection). Never
    overlaps a range this process handed out lately: a swarm draws its
    MAVLink, observer and control ports one after the other before anything
    binds them (a control port drawn inside the agents' MAVLink range failed
    a CI run with "Address already in use").
    """
    lo, hi = _ephemeral_range()
    low, high = (10000, lo) if lo - 10000 >= 4 * n + 1000 else (max(1024, hi + 1), 65535)
    if high - low < n + 1:
        low, high = 10000, 65535
    with _HANDED_LOCK:
        for _ in range(200):
            base = random.randrange(low, high - n)
            want = range(base, base + n)
            if any(want.start < r.stop and r.start < want.stop for r in _HANDED_OUT):
                continue
            if _bindable(want, kind):
                _HANDED_OUT.append(want)
                return base
    raise RuntimeError("no free port range")


def _bindable(ports: range, kind: int) -> bool:
    """Whether every port in ``ports`` can be bound on 127.0.0.1 now."""
    socks = []
    try:
        for p in ports:
            s = socket.socket(socket.AF_INET, kind)
            socks.append(s)
            s.bind(("127.0.0.1", p))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


class GroundTruth(threading.Thread):
    """Reads every vehicle's observer stream; keeps ``(t, uav, x, y)`` samples.

    One thread polls all the observer sockets at once and sleeps until one has
    datagrams (at K = 50 the old way, a non-blocking read of every connection
    200 times a second, cost the demo a quarter of a core with nothing to read).
    """

    def __init__(
        self,
        info: SwarmInfo,
        observer_base: int,
        on_sample: Callable[[float, int, float, float], None] | None = None,
    ) -> None:
        super().__init__(daemon=True, name="ground-truth")
        self.info = info
        self.origin = Origin(*info.origin)
        self.socks: list[socket.socket] = []
        for i in range(len(info.uavs)):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", observer_base + i))
            sock.setblocking(False)
            self.socks.append(sock)
        self._decoders = [mavlink2.MAVLink(None) for _ in self.socks]
        self.senders: dict[int, tuple[str, int]] = {}
        """Each vehicle's address (by its index in ``info.uavs``), once its stream came."""
        self.samples: list[tuple[float, int, float, float]] = []
        self.on_sample = on_sample
        self._halt = threading.Event()

    def run(self) -> None:
        poller = select.poll()
        by_fd = {}
        for i, sock in enumerate(self.socks):
            poller.register(sock.fileno(), select.POLLIN)
            by_fd[sock.fileno()] = i
        while not self._halt.is_set():
            for fd, _ in poller.poll(100):
                i = by_fd[fd]
                self._read(i)

    def _read(self, i: int) -> None:
        sock, decoder, uav = self.socks[i], self._decoders[i], self.info.uavs[i]
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # closed by stop()
                return
            self.senders[i] = (addr[0], addr[1])
            try:
                msgs = decoder.parse_buffer(data) or []
            except mavlink2.MAVError:
                continue  # (the mock's own stream: a bad frame would be its bug, not ours)
            for m in msgs:
                if m.get_msgId() != mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                    continue
                x, y = to_local(self.origin, m.lat / 1e7, m.lon / 1e7)
                t = time.time()
                self.samples.append((t, uav, x, y))
                if self.on_sample is not None:
                    self.on_sample(t, uav, x, y)

    def stop(self) -> None:
        """Stop reading and close the sockets."""
        self._halt.set()
        self.join(timeout=2)
        for sock in self.socks:
            sock.close()

    def edge_lengths(
        self, edges_at: Callable[[float], list[tuple[int, int]]] | None = None
    ) -> list[tuple[float, float]]:
        """``(t, longest Ẽ edge)`` at every sample, from each vehicle's latest position.

        ``edges_at`` gives the edges in force at a time (default: the configured Ẽ).
        """
        latest: dict[int, tuple[float, float]] = {}
        out = []
        edges, edges_t = list(self.info.edges), -math.inf
        for t, u, x, y in sorted(self.samples):
            latest[u] = (x, y)
            if edges_at is not None and t - edges_t > 0.05:
                edges, edges_t = edges_at(t), t
            if all(a in latest and b in latest for a, b in edges):
                longest = max((math.dist(latest[a], latest[b]) for a, b in edges), default=0.0)
                out.append((t, longest))
        return out

    def positions_at(self, t: float) -> dict[int, tuple[float, float]]:
        """Each vehicle's latest position at time ``t``."""
        latest: dict[int, tuple[float, float]] = {}
        for ts, u, x, y in self.samples:
            if ts > t:
                break
            latest[u] = (x, y)
        return latest

    def rate_hz(self) -> float:
        """Samples per second per vehicle."""
        if len(self.samples) < 2:
            return 0.0
        span = self.samples[-1][0] - self.samples[0][0]
        return len(self.samples) / len(self.info.uavs) / span if span > 0 else 0.0


def _terminate(procs: list[subprocess.Popen[bytes]], grace_s: float = 5.0) -> None:
    """SIGTERM each process's group, then SIGKILL those still running after ``grace_s``."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    deadline = time.time() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


class LocalSwarm:
    """Start the mock fleet and the agents for ``scenario``; stop them all on exit.

    Reserve airframes (``reserves``) get a mock vehicle but no agent until
    :meth:`start_agent` with ``join=True``. ``per_process`` agents share one
    ``tpmp agent --ids`` process, except those in ``solo`` (one to be killed,
    say), which get their own. With ``router``, a ``tpmp router`` process is
    started first and every agent and ground station is a Zenoh client of it
    (simulation only: a deployed swarm runs peer-to-peer).
    """

    def __init__(
        self,
        scenario: Scenario,
        workdir: Path,
        *,
        flavour: str = "px4",
        name: str | None = None,
        on_truth: Callable[[float, int, float, float], None] | None = None,
        reserves: tuple[UavSpec, ...] = (),
        per_process: int = 1,
        solo: tuple[int, ...] = (),
        router: bool = False,
        **swarm: object,
    ) -> None:
        k = len(scenario.uavs) + len(reserves)
        self.router_port = free_port_base(1, socket.SOCK_STREAM) if router else None
        """The router's TCP port on loopback, with ``router``."""
        self.files: SwarmFiles = write_swarm_files(
            scenario,
            workdir,
            name=name or f"s{random.randrange(1 << 30)}",
            mavlink_base=free_port_base(k),
            observer_base=free_port_base(k),
            zenoh_base=free_port_base(k, socket.SOCK_STREAM),
            flavour=flavour,
            reserves=reserves,
            router=None if self.router_port is None else f"tcp/127.0.0.1:{self.router_port}",
            **swarm,  # type: ignore[arg-type]
        )
        self.reserves = {u.id for u in reserves}
        if per_process < 1:
            raise ValueError(f"per_process {per_process}: expected 1 or more")
        self.per_process = per_process
        self.solo = set(solo)
        self.control_port = free_port_base(1)
        self.info = SwarmInfo.load(self.files.swarm)
        self.workdir = workdir
        self.on_truth = on_truth
        self.procs: list[subprocess.Popen[bytes]] = []
        self.mock: subprocess.Popen[bytes] | None = None
        """The `tpmp sitl` process, once started."""
        self.router: subprocess.Popen[bytes] | None = None
        """The `tpmp router` process, once started (with ``router``)."""
        self.agents: dict[int, subprocess.Popen[bytes]] = {}
        """UAV id -> the process running its agent (shared by a hosted group)."""
        self.logs: list[Path] = []

    def _spawn(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        log = self.workdir / f"{name}.log"
        self.logs.append(log)
        with log.open("wb") as out:
            p = subprocess.Popen(
                [sys.executable, "-m", "tpmp", *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                start_new_session=True,
            )
        self.procs.append(p)
        return p

    def __enter__(self) -> LocalSwarm:
        f = self.files
        try:
            if self.router_port is not None:
                self.router = self._spawn("router", "router", "--swarm", str(f.swarm))
                wait_listening(self.router_port, self.router)
            self.mock = self._spawn(
                "sitl",
                "sitl",
                "--config",
                str(f.sitl),
                "--base-port",
                str(f.mavlink_base),
                "--observer-base-port",
                str(f.observer_base),
                "--control-port",
                str(self.control_port),
                "-q",  # refusals are warnings only: a log line per ignored setpoint costs CPU
            )
            self.truth = GroundTruth(self.info, f.observer_base, self.on_truth)
            self.truth.start()
            flying = [u for u in self.info.uavs if u not in self.reserves]
            grouped = [u for u in flying if u not in self.solo]
            for u in flying:
                if u in self.solo or self.per_process == 1:
                    self.start_agent(u)
            if self.per_process > 1:
                for i in range(0, len(grouped), self.per_process):
                    self.start_group(grouped[i : i + self.per_process])
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop the agents, then the mock and the router: SIGTERM each group, SIGKILL after 5 s.

        The agents go first, while their autopilots still answer: each puts back the
        parameters it changed on its way out, which against a stopped mock waits out the
        parameter timeouts instead (about 3 s a swarm).
        """
        _terminate([p for p in self.procs if p not in (self.mock, self.router)])
        _terminate([p for p in (self.mock, self.router) if p is not None])
        truth = getattr(self, "truth", None)
        if truth is not None:
            truth.stop()

    def start_agent(self, uav: int, *, join: bool = False) -> subprocess.Popen[bytes]:
        """Start one UAV's agent (``join``: into the running swarm)."""
        args = ["agent", "--config", str(self.files.swarm), "--id", str(uav)]
        p = self._spawn(
            f"agent{uav}{'-join' if join else ''}", *args, *(["--join"] if join else [])
        )
        self.agents[uav] = p
        return p

    def start_group(self, uavs: list[int]) -> subprocess.Popen[bytes]:
        """Start one process hosting the agents of ``uavs`` (``tpmp agent --ids``)."""
        ids = ",".join(map(str, uavs))
        p = self._spawn(
            f"agents{uavs[0]}-{uavs[-1]}", "agent", "--config", str(self.files.swarm), "--ids", ids
        )
        for u in uavs:
            self.agents[u] = p
        return p

    def processes(self) -> list[subprocess.Popen[bytes]]:
        """The agent processes, each once (a hosted group is one)."""
        return list({p.pid: p for p in self.agents.values()}.values())

    def kill_agent(self, uav: int) -> None:
        """SIGKILL one agent's process (its vehicle flies on, without setpoints).

        A hosted agent's whole group goes with it: give it a ``solo`` process.
        """
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.agents[uav].pid, signal.SIGKILL)
        self.agents[uav].wait()

    def fault(self, uav: int, fault: str) -> None:
        """Inject a fault into one UAV's mock vehicle through ``tpmp sitl fault``."""
        index = self.info.uavs.index(uav)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "tpmp",
                "sitl",
                "fault",
                "--control-port",
                str(self.control_port),
                "--vehicle",
                str(index),
                fault,
            ],
            check=True,
            capture_output=True,
            timeout=30,
        )

    def dead_agents(self) -> list[int]:
        """UAV ids whose agent process has exited."""
        return [u for u, p in self.agents.items() if p.poll() is not None]

    def log_tails(self, chars: int = 1500) -> str:
        """The end of every child's log, for error messages."""
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-chars:]}"
            for p in self.logs
            if p.exists()
        )

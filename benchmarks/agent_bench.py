"""Agent benchmark: target-to-commit latency, CPU and memory per agent, for K agents.

    python -m benchmarks.agent_bench [--full 5 10] [--ideal 5 10 25 50] [--targets 5] [--secure]
    python -m benchmarks.agent_bench --full --ideal --traffic 25 50 100 [--window 10]
    python -m benchmarks.agent_bench --full --ideal 25 50 --per-process 0
    python -m benchmarks.agent_bench --full --ideal 25 50 --per-process 0 --router

Two set-ups, both real processes on loopback:

* ``full``: ``tpmp sitl`` and K ``tpmp agent`` processes, the whole agent
  (Zenoh, MAVLink link, setpoint stream at 20 Hz, safety monitor).
* ``ideal``: K protocol agents with ideal airframes
  (``python -m tests.agent.zenoh_swarm``): the same protocol and Zenoh bus, no
  autopilot. On two cores, the full stack stops keeping its autopilots' 20 Hz
  streams (and PX4's offboard-loss failsafe trips) somewhere above 10 agents,
  so the larger swarms are measured this way. ``--per-process N`` hosts N
  of them per process (0: the demo's rule, :func:`gcs.local.agents_per_process`),
  each with its own Zenoh session and thread, as :mod:`agent.host` hosts
  full agents. ``--router`` makes every agent and the ground station a
  Zenoh client of one ``tpmp router`` process (K links, not K²) instead of
  a peer of every other.

Targets are submitted one at a time from a ground-station session; latency is
from the submission to the arrival of the round's decision at the ground
station: one Zenoh hop, as for every agent (each commits its leg on that
message). The round's messages split it: open (submission → round opened,
naming the root the coordinator elected: KMA), TP3 (→ the root's result) and
ULMC (→ decision: the coordinator computes the bids); median and p95 over
the targets. (Before issue 16, KMA and ULMC were each a round trip to every
agent, and ``root`` marked KMA's end.) CPU share (of one core) and
resident memory of every agent process are read from /proc over the window,
summed and divided by K. In ``ideal``, every agent also reports its bus's
refusals (a message whose key and content disagree, say): printed, as
they should be none.
``--traffic`` counts instead of timing: K protocol agents at rest, each
writing its bus's counts (:meth:`agent.zenoh_bus.ZenohBus.traffic`), and the
kernel's byte counts of each agent's TCP sockets (``ss``), per agent per
second. With ``--secure`` every row is measured twice: open (plain TCP) and secured
(``+tls``: mutual TLS and access control on every link, ``docs/security.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agent.messages import Decision, RoundStart, State, TargetSubmit, Tp3Done
from agent.pki import init_keys
from experiments.scenario import generate
from experiments.swarmfiles import write_swarm_files
from gcs.local import LocalSwarm, agents_per_process, free_port_base, wait_listening
from gcs.session import Session, SwarmInfo
from planner.ulmc import Profile

TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class _IdealSwarm:
    """K protocol agents with ideal airframes, one process each."""

    def __init__(
        self,
        k: int,
        seed: int,
        workdir: Path,
        keys: Path | None = None,
        per_process: int = 1,
        extra: tuple[str, ...] = (),
        router: bool = False,
    ) -> None:
        import socket

        self.router_port = free_port_base(1, socket.SOCK_STREAM) if router else None
        self.router: subprocess.Popen[bytes] | None = None
        self.files = write_swarm_files(
            generate(k, 0, seed),
            workdir,
            name=f"b{k}",
            mavlink_base=free_port_base(k),
            zenoh_base=free_port_base(k, socket.SOCK_STREAM),
            v_max=12.0,
            a_max=2.0,
            keys=keys,
            router=None if self.router_port is None else f"tcp/127.0.0.1:{self.router_port}",
        )
        self.info = SwarmInfo.load(self.files.swarm)
        self.agents: list[subprocess.Popen[bytes]] = []
        self.per_process = per_process or agents_per_process(k)
        self.extra = extra
        """More arguments for every ``tests.agent.zenoh_swarm`` process."""
        self.counts = workdir / "traffic"
        shutil.rmtree(self.counts, ignore_errors=True)
        self.counts.mkdir(parents=True)

    def __enter__(self) -> _IdealSwarm:
        if self.router_port is not None:
            with (self.counts.parent / "router.log").open("wb") as err:
                self.router = subprocess.Popen(
                    [sys.executable, "-m", "tpmp", "router", "--swarm", str(self.files.swarm)],
                    stdout=err,
                    stderr=err,
                    start_new_session=True,
                )
            wait_listening(self.router_port, self.router)
        ids, n = list(self.info.uavs), self.per_process
        for group in (ids[i : i + n] for i in range(0, len(ids), n)):
            with (self.counts.parent / f"agents-{group[0]}.log").open("wb") as err:
                self.agents.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "tests.agent.zenoh_swarm",
                            "--config",
                            str(self.files.swarm),
                            *[a for u in group for a in ("--id", str(u))],
                            "--traffic",
                            str(self.counts / "{id}.json"),
                            *self.extra,
                        ],
                        stdout=err,  # Zenoh logs here: agents-<first id>.log
                        stderr=err,  # and a traceback
                        start_new_session=True,
                    )
                )
        return self

    def refused(self) -> tuple[int, list[str]]:
        """How many messages the agents' buses refused so far, and the last few reasons."""
        n, last = 0, []
        for u in self.info.uavs:
            data = _read(self.counts / f"{u}.json")
            if data is not None:
                n += int(data.get("n_refused", 0))
                last += [f"UAV {u}: {r}" for r in data.get("refused", [])[-3:]]
        return n, last

    def __exit__(self, *exc: object) -> None:
        for group in (self.agents, [self.router] if self.router is not None else []):
            for p in group:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
            for p in group:
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()

    def processes(self) -> list[subprocess.Popen[bytes]]:
        """The agent processes (not the router's)."""
        return list(self.agents)


def _keys(work: Path, name: str, k: int) -> Path:
    """A fresh keys folder for swarm ``name`` of ``k`` UAVs on loopback."""
    keys = work / "keys"
    shutil.rmtree(keys, ignore_errors=True)
    init_keys(keys, name, [(u, ["127.0.0.1"]) for u in range(k)], ["ops"])
    return keys


def bench(
    k: int,
    n_targets: int,
    seed: int,
    mode: str,
    secure: bool = False,
    per_process: int = 1,
    router: bool = False,
) -> dict[str, Any]:
    """Measure one swarm size in one set-up (``secure``: mutual TLS and access control).

    ``router`` (ideal only): every node a client of one router process.
    """
    rng = np.random.default_rng(seed)
    label = f"{mode}+tls" if secure else f"{mode}+rt" if router else mode
    work = Path(tempfile.gettempdir()) / f"tpmp-agent-bench-{label}-{k}"
    name = f"b{k}"
    keys = _keys(work, name, k) if secure else None
    swarm: Any = (
        LocalSwarm(
            generate(k, 0, seed), work, name=name, v_max=12.0, a_max=2.0, keys=keys, router=router
        )
        if mode == "full"
        else _IdealSwarm(k, seed, work, keys, per_process, router=router)
    )
    with swarm, Session(swarm.info, connect_timeout_s=60) as s:
        ready: set[int] = set()
        deadline = time.time() + 60 + 4 * k
        while len(ready) < k:
            if time.time() > deadline:
                raise RuntimeError(f"K={k} {mode}: only {len(ready)} agents ready; logs in {work}")
            ready |= {
                m.uav for _, _, m, _ in s.drain(0.2) if isinstance(m, State) and m.phase == "ready"
            }
        time.sleep(2.0)
        procs = swarm.processes()
        pids = [p.pid for p in procs]
        rt = swarm.router.pid if swarm.router is not None else None
        cpu0, t0 = [_cpu_s(p) for p in pids], time.time()
        rt0 = _cpu_s(rt) if rt is not None else 0.0
        lat, stages = [], []
        for _ in tqdm(range(n_targets), desc=f"{mode} K={k}", leave=False):
            x, y = rng.uniform(-150, 150, 2)
            s.drain()
            sent = time.time()
            reply = s.submit(TargetSubmit(x=float(x), y=float(y)))
            seen: dict[type, float] = {}
            decision: Decision | None = None
            r = None
            end = time.time() + 60
            while decision is None and time.time() < end:
                for at, _, m, _ in s.drain(0.01):
                    if isinstance(m, RoundStart) and m.target_id == reply.target_id:
                        r = m.r
                    if r is not None and getattr(m, "r", None) == r:
                        seen.setdefault(type(m), at)
                        if isinstance(m, Decision):
                            decision = m
            if decision is None:
                raise RuntimeError(f"K={k} {mode}: no decision within 60 s; logs in {work}")
            lat.append((seen[Decision] - sent) * 1e3)
            stages.append(
                [
                    (seen.get(RoundStart, np.nan) - sent) * 1e3,
                    (seen.get(Tp3Done, np.nan) - seen.get(RoundStart, np.nan)) * 1e3,
                    (seen[Decision] - seen.get(Tp3Done, np.nan)) * 1e3,
                ]
            )
            prof = Profile(decision.t_dep, decision.t_move * 12.0, 12.0, 2.0)
            time.sleep(max(0.0, prof.t_end - time.time()) + 2.0)  # the next round starts at rest
        span = time.time() - t0
        cpu = [(_cpu_s(p) - c) / span for p, c in zip(pids, cpu0, strict=True)]
        rss = [_rss_mb(p) for p in pids]
        router_use = (
            ((_cpu_s(rt) - rt0) / span, _rss_mb(rt)) if rt is not None else (np.nan, np.nan)
        )
        refused, reasons = swarm.refused() if mode == "ideal" else (0, [])
    st = np.nanmedian(np.array(stages), axis=0)
    return {
        "mode": label,
        "K": k,
        "latency_median_ms": statistics.median(lat),
        "latency_p95_ms": float(np.percentile(lat, 95)),
        "latency_max_ms": max(lat),
        "open_ms": float(st[0]),
        "tp3_ms": float(st[1]),
        "ulmc_ms": float(st[2]),
        "cpu_per_agent": float(np.sum(cpu)) / k,
        "rss_mb_per_agent": float(np.sum(rss)) / k,
        "processes": len(pids),
        "router_cpu": router_use[0],
        "router_rss_mb": router_use[1],
        "refused": refused,
        "refused_last": reasons,
    }


def _tcp_bytes() -> dict[int, tuple[int, int]]:
    """Bytes received and sent on loopback TCP, per process, from the kernel (``ss -tinp``)."""
    out = subprocess.run(["ss", "-tinpH"], capture_output=True, text=True, check=True).stdout
    per: dict[int, list[int]] = {}
    pid: int | None = None
    for line in out.splitlines():
        if "pid=" in line:
            pid = int(line.split("pid=", 1)[1].split(",", 1)[0])
            continue
        if pid is None:
            continue
        c = per.setdefault(pid, [0, 0])
        for field in line.split():
            if field.startswith("bytes_received:"):
                c[0] += int(field.split(":", 1)[1])
            elif field.startswith("bytes_acked:"):
                c[1] += int(field.split(":", 1)[1])
        pid = None
    return {p: (r, s) for p, (r, s) in per.items()}


def _counts(path: Path) -> tuple[float, dict[str, dict[str, list[int]]]] | None:
    data = _read(path)
    return None if data is None else (float(data["t"]), data["traffic"])


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data


def _heard_all(path: Path, k: int) -> bool:
    """True once the agent writing ``path`` has heard the state of every other agent."""
    data = _read(path)
    return data is not None and int(data.get("heard", 0)) >= k - 1


def _rate(
    a: tuple[float, dict[str, dict[str, list[int]]]],
    b: tuple[float, dict[str, dict[str, list[int]]]],
    way: str,
    leaves: tuple[str, ...] | None,
    i: int,
) -> float:
    """Samples (``i=0``) or bytes (``i=1``) per second between counts ``a`` and ``b``."""

    def total(c: dict[str, dict[str, list[int]]]) -> int:
        return sum(v[i] for leaf, v in c[way].items() if leaves is None or leaf in leaves)

    return (total(b[1]) - total(a[1])) / (b[0] - a[0])


def traffic(
    k: int, seed: int, window_s: float, per_process: int = 1, router: bool = False
) -> dict[str, Any]:
    """State traffic per agent per second, K protocol agents at rest (counted, not timed).

    Counted at each agent's bus (samples and payload bytes its subscribers
    received, and what it put) and in the kernel (bytes on its TCP sockets,
    Zenoh's framing included), over ``window_s`` once every agent has heard
    every other (or after ``60 + 4 K`` s, with ``up`` saying how many had).
    """
    work = Path(tempfile.gettempdir()) / f"tpmp-agent-bench-traffic-{k}{'-rt' if router else ''}"
    with _IdealSwarm(k, seed, work, per_process=per_process, router=router) as swarm:
        files = [swarm.counts / f"{u}.json" for u in swarm.info.uavs]
        deadline = time.time() + 60 + 4 * k
        while not all(_heard_all(f, k) for f in files) and time.time() < deadline:
            time.sleep(1.0)
        time.sleep(3.0)  # every subscription declared
        up = sum(_heard_all(f, k) for f in files)
        c0, tcp0 = [_counts(f) for f in files], _tcp_bytes()
        time.sleep(window_s)
        c1, tcp1 = [_counts(f) for f in files], _tcp_bytes()
        pids = [p.pid for p in swarm.agents]
        refused, _ = swarm.refused()
    rows = []
    st = ("state", "summary")
    for a, b in zip(c0, c1, strict=True):
        if a is None or b is None or b[0] <= a[0]:
            continue
        rows.append(
            [
                _rate(a, b, way, leaves, i)
                for leaves in (st, None)
                for way in ("in", "out")
                for i in (0, 1)
            ]
        )
    tcp = [
        (
            (tcp1[p][0] - tcp0[p][0]) / window_s,
            (tcp1[p][1] - tcp0[p][1]) / window_s,
        )
        for p in pids
        if p in tcp0 and p in tcp1
    ]
    m = np.mean(np.array(rows), axis=0) if rows else np.full(8, np.nan)
    t = np.sum(np.array(tcp), axis=0) / k if tcp else np.full(2, np.nan)  # per agent
    return {
        "K": k,
        "agents": up,
        "rates": [float(v) for v in m],
        "tcp": list(map(float, t)),
        "refused": refused,
    }


def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", type=int, nargs="*", default=[5, 10])
    ap.add_argument("--ideal", type=int, nargs="*", default=[5, 10, 25, 50])
    ap.add_argument("--targets", type=int, default=5)
    ap.add_argument(
        "--traffic", type=int, nargs="*", default=[], help="state traffic rows at these K"
    )
    ap.add_argument("--window", type=float, default=10.0, help="traffic counting window, s")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument(
        "--per-process",
        type=int,
        default=1,
        help="ideal agents hosted per process (0: the demo's rule)",
    )
    ap.add_argument(
        "--secure", action="store_true", help="each row also with mutual TLS + access control"
    )
    ap.add_argument(
        "--router",
        action="store_true",
        help="ideal and traffic rows: every node a Zenoh client of one tpmp router process",
    )
    args = ap.parse_args()
    if args.traffic:
        _traffic_table(args.traffic, args.seed, args.window, args.per_process, args.router)
    if not args.full and not args.ideal:
        return
    print(f"target -> every agent committed ({args.targets} targets per row)", flush=True)
    print(
        f"{'set-up':>9} {'K':>4} {'median ms':>10} {'p95 ms':>8} {'max ms':>8} {'open ms':>8} "
        f"{'TP3 ms':>7} "
        f"{'ULMC ms':>8} {'CPU/agent':>10} {'RSS MB/agent':>13} {'procs':>6} {'refused':>8}"
    )
    runs = [("full", k) for k in args.full] + [("ideal", k) for k in args.ideal]
    for mode, k, secure in [(m, k, s) for m, k in runs for s in (False, True)[: 1 + args.secure]]:
        try:
            r = bench(k, args.targets, args.seed, mode, secure, args.per_process, args.router)
        except RuntimeError as e:  # a size this machine cannot carry: say so, go on
            print(f"{mode:>9} {k:>4} failed: {str(e).splitlines()[0]}", flush=True)
            continue
        print(
            f"{r['mode']:>9} {r['K']:>4} {r['latency_median_ms']:>10.1f} "
            f"{r['latency_p95_ms']:>8.1f} {r['latency_max_ms']:>8.1f} {r['open_ms']:>8.1f} "
            f"{r['tp3_ms']:>7.1f} {r['ulmc_ms']:>8.1f} "
            f"{100 * r['cpu_per_agent']:>9.1f}% {r['rss_mb_per_agent']:>13.0f} "
            f"{r['processes']:>6} {r['refused']:>8}",
            flush=True,
        )
        if not np.isnan(r["router_cpu"]):
            print(
                f"    router: {100 * r['router_cpu']:.1f}% of a core, {r['router_rss_mb']:.0f} MB",
                flush=True,
            )
        for line in r["refused_last"][:5]:
            print(f"    refused: {line}", flush=True)


def _traffic_table(
    ks: list[int], seed: int, window_s: float, per_process: int, router: bool = False
) -> None:
    """Print messages and bytes per agent per second at each K."""
    print(f"traffic per agent per second, protocol agents at rest ({window_s:g} s window)")
    print(
        f"{'K':>4} {'up':>4} {'state in':>9} {'B in':>8} {'state out':>9} {'B out':>7} "
        f"{'all in':>7} {'B in':>8} {'all out':>7} {'B out':>7} {'TCP in B':>9} {'TCP out B':>9}"
        f" {'refused':>8}"
    )
    for k in ks:
        try:
            r = traffic(k, seed, window_s, per_process, router)
        except RuntimeError as e:
            print(f"{k:>4} failed: {str(e).splitlines()[0]}", flush=True)
            continue
        v, t = r["rates"], r["tcp"]
        print(
            f"{k:>4} {r['agents']:>4} {v[0]:>9.1f} {v[1]:>8.0f} {v[2]:>9.1f} {v[3]:>7.0f} "
            f"{v[4]:>7.1f} {v[5]:>8.0f} {v[6]:>7.1f} {v[7]:>7.0f} {t[0]:>9.0f} {t[1]:>9.0f}"
            f" {r['refused']:>8}",
            flush=True,
        )


if __name__ == "__main__":
    main()

"""Scale benchmark: what a hovering agent costs, one process per agent vs hosted in groups.

    python -m benchmarks.scale_bench [--k 10 25 50] [--per-process 1 0] [--window 20]

For each K and each set-up it starts ``tpmp sitl`` and the K agents
(:class:`gcs.local.LocalSwarm`; ``--per-process 1``: a process each, as
deployed; ``N`` > 1: ``tpmp agent --ids`` groups of N; ``0``: the demo's rule,
:func:`gcs.local.agents_per_process`), waits for the formation (reporting how
many of K came up if not all did), then measures a hovering window:

* CPU share of one core and resident memory per agent: every agent process's
  ``utime + stime`` and ``VmRSS`` from /proc, summed, divided by K (the
  mock's own CPU share is printed beside, for the whole fleet);
* Zenoh traffic per agent per second, sent and received, messages and payload
  bytes: a ground-station session subscribed to ``tpmp/<swarm>/**`` hears
  every put once; each is sent by one agent and received by as many agents as
  subscribe to its key (states, plan, targets, command, events: every other
  agent up; an inbox: one; routes: none), so the figures are payload counts
  without Zenoh's framing;
* setpoints kept: from the mock's side, the SET_POSITION_TARGET_* each
  vehicle received from the agent's component (``tpmp sitl``'s control
  port, ``received`` counts) over the window, as a rate per vehicle (median
  and minimum, and how many vehicles got under 18 Hz of the configured 20);
  and the ``taken_over`` alarms raised in the window (PX4's offboard loss, say).

No assertions: figures only (docs/results.md holds the recorded ones).
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from agent.host import HOSTED_ENDS
from agent.messages import Alarm, Event, State
from experiments.scenario import generate
from gcs.local import LocalSwarm, agents_per_process
from gcs.session import Session
from sitl_mock.control import request

TICK = os.sysconf("SC_CLK_TCK")
SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")
AGENT_COMPONENT = 191
ENDS = (*HOSTED_ENDS, "startup_failed")
"""Event codes of an agent that will not come up."""


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _receivers(key: str, up: int, followers: dict[int, int]) -> int:
    """How many agents receive a put on ``key`` when ``up`` agents are up: the subscriptions
    of docs/protocol.md ("State traffic"): a full-rate state its followers (the UAV's
    Ẽ-neighbours and the coordinator, UAV 0), a summary and the swarm-wide keys everyone."""
    if key.endswith("/routes"):
        return 0
    if key.endswith("/inbox"):
        return 1
    parts = key.split("/")
    if key.endswith("/state") and len(parts) >= 4 and parts[-3] == "uav" and parts[-2].isdigit():
        return min(followers.get(int(parts[-2]), up - 1), up - 1)
    return max(0, up - 1)


def bench(k: int, per_process: int, window_s: float, seed: int, router: bool) -> dict[str, Any]:
    """Measure one swarm size in one set-up."""
    pp = per_process or agents_per_process(k)
    work = Path(tempfile.gettempdir()) / f"tpmp-scale-bench-{k}-{pp}"
    sc = generate(k, 0, seed)
    degree = {u: sum(1 for e in sc.edges if u in e) for u in range(k)}
    followers = {u: d + (0 if u == 0 or (0, u) in sc.edges or (u, 0) in sc.edges else 1)
                 for u, d in degree.items()}  # fmt: skip
    out: dict[str, Any] = {"K": k, "per_process": pp, "router": router}
    swarm = LocalSwarm(
        sc, work, v_max=12.0, a_max=2.0, per_process=pp, name=f"sb{k}x{pp}", router=router
    )
    started = time.time()
    with swarm, Session(swarm.info, connect_timeout_s=60) as s:
        ready: set[int] = set()
        failed: set[int] = set()  # agents that exited, or ended inside a hosting process
        deadline = time.time() + 60 + 4 * k
        while len(ready | failed) < k and time.time() < deadline:
            for _, _, m, _ in s.drain(0.2):
                if isinstance(m, State) and m.phase == "ready":
                    ready.add(m.uav)
                elif isinstance(m, Event) and m.uav is not None and m.code in ENDS:
                    failed.add(m.uav)
            failed |= set(swarm.dead_agents())
        out["up"] = len(ready - failed)
        out["startup_s"] = time.time() - started
        time.sleep(2.0)
        procs = swarm.processes()
        sitl = swarm.mock
        assert sitl is not None
        pids = [p.pid for p in procs if p.poll() is None]
        s.drain()
        cpu0 = [_cpu_s(p) for p in pids]
        hub = swarm.router.pid if swarm.router is not None else None
        hub0 = _cpu_s(hub) if hub is not None else 0.0
        sitl0, t0 = _cpu_s(sitl.pid), time.time()
        msgs = sent_b = recv_m = recv_b = 0
        taken_over = 0
        while time.time() < t0 + window_s:
            for _, key, msg, raw in s.drain(0.1):
                if "/alive/" in key:
                    continue
                n = _receivers(key, out["up"], followers)
                msgs += 1
                sent_b += len(raw)
                recv_m += n
                recv_b += n * len(raw)
                if isinstance(msg, Alarm) and msg.kind == "taken_over":
                    taken_over += 1
        span = time.time() - t0
        cpu = sum(_cpu_s(p) - c for p, c in zip(pids, cpu0, strict=True)) / span
        rss = sum(_rss_mb(p) for p in pids)
        out["sitl_cpu"] = (_cpu_s(sitl.pid) - sitl0) / span
        out["router_cpu"] = (_cpu_s(hub) - hub0) / span if hub is not None else 0.0
        rates = []
        for i in range(k):
            try:
                ans = request(
                    swarm.control_port, {"op": "received", "vehicle": i, "since_wall_s": t0}
                )
            except (OSError, ValueError):  # no answer, or a vehicle's MAVLink on a reused port
                continue
            n = sum(
                c[-1]
                for c in ans.get("counts", [])
                if c[4] in SETPOINTS and c[3] == AGENT_COMPONENT
            )
            rates.append(n / span)
    out.update(
        processes=len(pids),
        cpu_per_agent=cpu / k,
        rss_mb_per_agent=rss / k,
        sent_msgs=msgs / span / k,
        sent_bytes=sent_b / span / k,
        recv_msgs=recv_m / span / k,
        recv_bytes=recv_b / span / k,
        sp_median_hz=statistics.median(rates) if rates else float("nan"),
        sp_min_hz=min(rates, default=float("nan")),
        sp_under_18=sum(1 for r in rates if r < 18.0),
        taken_over=taken_over,
    )
    return out


def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, nargs="*", default=[10, 25, 50])
    ap.add_argument(
        "--per-process", type=int, nargs="*", default=[1, 0], help="1: a process each; 0: auto"
    )
    ap.add_argument("--window", type=float, default=20.0, help="hovering window measured, s")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--router", action="store_true", help="agents as clients of `tpmp router`")
    args = ap.parse_args()
    print(
        f"hovering, {args.window:g} s window; {os.cpu_count()} cores, {socket.gethostname()}; "
        "traffic is Zenoh payload per agent per second",
        flush=True,
    )
    print(
        f"{'K':>4} {'per proc':>8} {'procs':>5} {'up':>4} {'start s':>7} {'CPU/agent':>9} "
        f"{'RSS MB':>6} {'mock CPU':>8} {'router':>6} {'tx msg/s':>8} {'tx B/s':>8} "
        f"{'rx msg/s':>8} {'rx B/s':>8} {'sp med Hz':>9} {'sp min Hz':>9} {'<18 Hz':>6} "
        f"{'taken over':>10}"
    )
    for k in args.k:
        for pp in args.per_process:
            try:
                r = bench(k, pp, args.window, args.seed, args.router)
            except (RuntimeError, OSError) as e:  # a size this machine cannot carry: say so
                print(f"{k:>4} {pp:>8} failed: {str(e).splitlines()[0]}", flush=True)
                continue
            print(
                f"{r['K']:>4} {r['per_process']:>8} {r['processes']:>5} {r['up']:>4} "
                f"{r['startup_s']:>7.0f} {100 * r['cpu_per_agent']:>8.1f}% "
                f"{r['rss_mb_per_agent']:>6.0f} {100 * r['sitl_cpu']:>7.0f}% "
                f"{100 * r['router_cpu']:>5.0f}% "
                f"{r['sent_msgs']:>8.1f} {r['sent_bytes']:>8.0f} {r['recv_msgs']:>8.1f} "
                f"{r['recv_bytes']:>8.0f} {r['sp_median_hz']:>9.1f} {r['sp_min_hz']:>9.1f} "
                f"{r['sp_under_18']:>6} {r['taken_over']:>10}",
                flush=True,
            )


if __name__ == "__main__":
    main()

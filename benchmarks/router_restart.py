"""A router restarted under a live swarm: does the heal end in one swarm?  Trials, counted.

    flock /work/cpu.lock python -m benchmarks.router_restart [--trials 14] [--k 3] [--gap-s 3]

Each trial builds a fresh K-UAV swarm of protocol agents with ideal
airframes (:mod:`tests.agent.zenoh_swarm`: the real protocol and bus, one
session and thread each) behind a real ``tpmp router``, waits until the
coordinator is ready, SIGKILLs the router, waits until every agent has lost
every peer, and starts a new router on the same port ``--gap-s`` after the
kill. The clients redial it one at a time, the scenario that split the swarm
in 2 of 14 trials before the backing rule (``docs/protocol.md``, "Routers").

A trial is *consistent* when, within ``--settle-s``, every agent still a
member agrees on the topology version and its members, every agent the
swarm took out has left, and no two agents decided different changes for
one version; *split* when two did; *unsettled* otherwise (the figures say
where each agent stood). No assertions: figures only, one line a trial and
a summary.
"""

from __future__ import annotations

import argparse
import json
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from agent.config import SwarmConfig, load
from agent.messages import Decision
from agent.protocol import Publish
from experiments.scenario import generate
from experiments.swarmfiles import write_swarm_files
from gcs.local import free_port_base
from tests.agent.zenoh_swarm import _Agent
from tests.conditions import wait_until
from tests.gcs.router_swarm import kill, one_swarm, start_router, stop_agents


class _Recording(_Agent):
    """An agent that notes every topology change it publishes (the harness's own record)."""

    def __init__(self, cfg: SwarmConfig, me: int, log: list[tuple[int, int, tuple[int, ...]]]):
        super().__init__(cfg, me, None)
        self.log = log
        self.lock = threading.Lock()

    def _execute(self, actions: list[Any]) -> None:
        for a in actions:
            if isinstance(a, Publish) and isinstance(a.msg, Decision):
                d = a.msg
                if d.outcome == "topology":
                    row = (self.me, d.version, tuple(sorted(d.members)))
                    with self.lock:
                        if row not in self.log:
                            self.log.append(row)
        super()._execute(actions)


def trial(k: int, seed: int, gap_s: float, settle_s: float, tmp: Path) -> dict[str, Any]:
    """One router restart; what happened, as a dict."""
    port = free_port_base(1, socket.SOCK_STREAM)
    files = write_swarm_files(
        generate(k, 0, seed),
        tmp,
        name=f"rr{port}",
        zenoh_base=free_port_base(k, socket.SOCK_STREAM),
        router=f"tcp/127.0.0.1:{port}",
    )
    cfg = load(files.swarm)
    log: list[tuple[int, int, tuple[int, ...]]] = []
    router = start_router(files.swarm, port, tmp / "router.log")
    agents = {u.id: _Recording(cfg, u.id, log) for u in cfg.uavs}
    out: dict[str, Any] = {}
    try:
        for a in agents.values():
            a.start()
        ids = sorted(agents)

        def assembled() -> bool:
            return all(len(a.proto.alive - {a.me}) == k - 1 for a in agents.values())

        wait_until(assembled, 60, what="the swarm assembled through the router")
        coord = agents[min(ids)]
        wait_until(lambda: coord.proto.ready(time.time()), 30, what="the coordinator ready")
        killed = time.time()
        kill(router)
        wait_until(
            lambda: all(a.proto.alive <= {a.me} for a in agents.values()), 15, what="peers lost"
        )
        time.sleep(max(0.0, killed + gap_s - time.time()))
        router = start_router(files.swarm, port, tmp / "router.log")
        healed = time.time()
        end = healed + settle_s
        while time.time() < end and not one_swarm(agents):
            time.sleep(0.1)
        settled = one_swarm(agents)
        if settled:
            time.sleep(2.0)  # anything decided late still shows
        by_version: dict[int, set[tuple[int, ...]]] = {}
        for _, v, members in log:
            by_version.setdefault(v, set()).add(members)
        split = any(len(m) > 1 for m in by_version.values())
        out |= {
            "outcome": "split" if split else ("consistent" if one_swarm(agents) else "unsettled"),
            "settle_s": round(time.time() - healed, 1) if settled else None,
            "decided": [list(r) for r in log],
            "end": {
                u: [a.proto.st.membership.value, a.proto.version, list(a.proto.topo.ids)]
                for u, a in agents.items()
            },
        }
    finally:
        stop_agents(agents.values())
        if router.poll() is None:
            kill(router)
    return out


def main() -> None:
    """Run the trials and print one JSON line each, then the counts."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=14)
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--gap-s", type=float, default=3.0, help="router down this long")
    ap.add_argument("--settle-s", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=2, help="the scenario's seed (the router test's)")
    args = ap.parse_args()
    counts: dict[str, int] = {}
    row: dict[str, Any]
    for i in range(args.trials):
        with tempfile.TemporaryDirectory(prefix="tpmp-rr-") as tmp:
            try:
                row = {"trial": i, **trial(args.k, args.seed, args.gap_s, args.settle_s, Path(tmp))}
            except (AssertionError, TimeoutError, OSError) as e:
                row = {"trial": i, "outcome": "failed", "error": str(e)[:300]}
        counts[row["outcome"]] = counts.get(row["outcome"], 0) + 1
        print(json.dumps(row), flush=True)
    print(
        f"trials={args.trials} k={args.k} gap_s={args.gap_s:g} "
        + " ".join(f"{k}={v}" for k, v in sorted(counts.items())),
        flush=True,
    )


if __name__ == "__main__":
    main()

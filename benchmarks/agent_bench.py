"""Agent benchmark: target-to-commit latency, CPU and memory per agent, for K agents.

    python -m benchmarks.agent_bench [--sizes 5 10 25 50] [--targets 8]

For each K: one ``tpmp sitl --count K`` and K ``tpmp agent`` processes on
loopback. Once the swarm is in formation, targets are submitted one at a
time from a ground-station session; latency is from the submission to the
arrival of the round's decision at the ground station, which is one Zenoh
hop, as it is for every agent (every agent commits its leg on that message).
The coordinator's stage times split it into KMA (bids in), TP3 (root done)
and ULMC (bids in, decision out). CPU share (of one core) and resident memory
of every agent process are read from /proc over the measuring window.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from agent.messages import Decision, RootElected, RoundStart, Tp3Done
from experiments.scenario import generate
from planner.ulmc import Profile
from tests.agent.swarm_proc import Swarm

TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def bench(k: int, n_targets: int, seed: int) -> dict[str, float]:
    """Measure one swarm size."""
    sc = generate(k, 0, seed)
    rng = np.random.default_rng(seed)
    logs = Path(tempfile.gettempdir()) / f"tpmp-agent-bench-{k}"
    with Swarm(sc, logs) as sw:
        sw.wait(sw.ready, 60 + 3 * k, f"{k} agents in formation")
        pids = [p.pid for p in sw.agents]
        cpu0, t0 = [_cpu_s(p) for p in pids], time.time()
        lat, stages = [], []
        for _ in tqdm(range(n_targets), desc=f"K={k}", leave=False):
            x, y = rng.uniform(-150, 150, 2)
            sent = time.time()
            reply = sw.submit(x, y)
            seen: dict[type, float] = {}
            r = None
            deadline = time.time() + 60
            done = 0
            while Decision not in seen and time.time() < deadline:
                sw.pump(0.01)
                for m, at in zip(sw.received[done:], sw.received_at[done:], strict=True):
                    if isinstance(m, RoundStart) and m.target_id == reply.target_id:
                        r = m.r
                    if r is not None and getattr(m, "r", None) == r:
                        seen.setdefault(type(m), at)
                done = len(sw.received)
            if Decision not in seen:
                raise RuntimeError(f"K={k}: no decision within 60 s; logs in {logs}")
            lat.append((seen[Decision] - sent) * 1e3)
            stages.append(
                [
                    (seen.get(RootElected, np.nan) - seen[RoundStart]) * 1e3,
                    (seen.get(Tp3Done, np.nan) - seen.get(RootElected, np.nan)) * 1e3,
                    (seen[Decision] - seen.get(Tp3Done, np.nan)) * 1e3,
                ]
            )
            # let the plan finish so the next round starts from a standing swarm
            d = next(m for m in sw.received if isinstance(m, Decision) and m.r == r)
            t_end = (
                d.t_dep
                + Profile(d.t_dep, d.t_move * sw.cfg.v_max, sw.cfg.v_max, sw.cfg.a_max).duration
            )
            time.sleep(max(0.0, t_end - time.time()) + 3.0)
            sw.received.clear()
            sw.received_at.clear()
        span = time.time() - t0
        cpu = [(_cpu_s(p) - c) / span for p, c in zip(pids, cpu0, strict=True)]
        rss = [_rss_mb(p) for p in pids]
    st = np.nanmedian(np.array(stages), axis=0)
    return {
        "K": k,
        "latency_median_ms": statistics.median(lat),
        "latency_p95_ms": float(np.percentile(lat, 95)),
        "kma_ms": float(st[0]),
        "tp3_ms": float(st[1]),
        "ulmc_ms": float(st[2]),
        "cpu_per_agent": float(np.mean(cpu)),
        "rss_mb_per_agent": float(np.mean(rss)),
    }


def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 25, 50])
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    rows = [bench(k, args.targets, args.seed) for k in args.sizes]
    print("target -> every agent committed (decision at the ground station, one hop)")
    print(
        f"{'K':>4} {'median ms':>10} {'p95 ms':>8} {'KMA ms':>7} {'TP3 ms':>7} {'ULMC ms':>8} "
        f"{'CPU/agent':>10} {'RSS MB/agent':>13}"
    )
    for r in rows:
        print(
            f"{r['K']:>4} {r['latency_median_ms']:>10.1f} {r['latency_p95_ms']:>8.1f} "
            f"{r['kma_ms']:>7.1f} {r['tp3_ms']:>7.1f} {r['ulmc_ms']:>8.1f} "
            f"{100 * r['cpu_per_agent']:>9.1f}% {r['rss_mb_per_agent']:>13.0f}"
        )


if __name__ == "__main__":
    main()

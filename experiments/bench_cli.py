"""``tpmp bench plan``: wall time per target of KMA + TP3 + ULMC against swarm size.

For every size K a scenario is generated (fixed seeds) and its targets are
planned one after another, each from the destinations of the previous one,
as the swarm would in sequential phases. Printed per K: the median and p95
wall time per target, TPUB steps (median, p95, max), and the one-off cost of
the topology's hop matrix, which KMA reuses for every target.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from experiments.scenario import generate
from planner import PlannerError, plan_target, ulmc

SIZES = (25, 50, 100, 250, 500, 1000)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp bench``."""
    p.add_argument("what", choices=["plan"], help="what to benchmark")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--targets", type=int, default=50, help="targets per size")
    p.add_argument("--seed", type=int, default=1)


def bench_plan(sizes: list[int], n_targets: int, seed: int) -> list[dict[str, float]]:
    """Run the benchmark; one row of figures per size."""
    rows = []
    for k in sizes:
        sc = generate(k, n_targets, seed)
        topo = sc.topology
        t0 = time.perf_counter()
        _ = topo.hop_matrix
        hop_ms = (time.perf_counter() - t0) * 1e3
        pos = sc.positions
        existing: dict[int, tuple[float, float]] = {}
        walls, steps, failures = [], [], 0
        for t in tqdm(sc.targets, desc=f"K={k}", leave=False):
            tau = (t.x, t.y)
            t0 = time.perf_counter()
            try:
                plan = plan_target(topo, pos, tau, existing, r_c=sc.r_c, r_s=sc.r_s)
            except PlannerError:
                failures += 1
                continue
            ulmc(pos, plan.result.destinations, v_max=sc.v_max)
            walls.append((time.perf_counter() - t0) * 1e3)
            steps.append(plan.result.steps)
            pos = plan.result.destinations
            existing[t.id] = tau
        rows.append(
            {
                "K": k,
                "median_ms": float(np.median(walls)),
                "p95_ms": float(np.percentile(walls, 95)),
                "steps_median": float(np.median(steps)),
                "steps_p95": float(np.percentile(steps, 95)),
                "steps_max": float(max(steps)),
                "hop_matrix_ms": hop_ms,
                "failures": failures,
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    """Print the benchmark table."""
    rows = bench_plan(args.sizes, args.targets, args.seed)
    print(f"KMA + TP3 + ULMC per target, {args.targets} targets per size, seed {args.seed}")
    print(
        f"{'K':>6} {'median ms':>10} {'p95 ms':>9} {'steps med':>10} {'steps p95':>10} "
        f"{'steps max':>10} {'hops ms':>8} {'failed':>7}"
    )
    for r in rows:
        print(
            f"{r['K']:>6} {r['median_ms']:>10.2f} {r['p95_ms']:>9.2f} {r['steps_median']:>10.0f} "
            f"{r['steps_p95']:>10.0f} {r['steps_max']:>10.0f} {r['hop_matrix_ms']:>8.1f} "
            f"{r['failures']:>7}"
        )
    return 0

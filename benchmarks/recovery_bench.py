"""Topology recovery vs C3RUN (paper §7.5, Fig. 19): ``python benchmarks/recovery_bench.py``.

For each swarm size, scenarios from :func:`experiments.scenario.generate` (one
per seed) lose one random UAV; we print the mean cumulative moving distance and
recovery delay of TPMP's recovery (Alg. 5, stepwise, and the same end reached by
one straight ULMC plan) and of C3RUN under both of our readings of its stop
rule (``planner.baselines.c3run``). By default the failing UAV is drawn among
the inner UAVs (degree ≥ 2): a leaf's departure needs no motion under either
algorithm. The paper reports −50.4 % distance and −8.3 % delay against C3RUN.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from experiments.scenario import generate
from planner import recover
from planner.baselines import c3run

COLUMNS = ("tpmp", "tpmp-direct", "c3run-connected", "c3run-relinked")


def run(size: int, seed: int, *, speed: float, inner_only: bool) -> dict[str, tuple[float, float]]:
    """Distance (m) and delay (s) of every method for one scenario and one failure."""
    sc = generate(size, 0, seed)
    topo, pos = sc.topology, sc.positions
    rng = np.random.default_rng([seed, size])
    pool = [u for u in topo.ids if topo.degree(u) >= 2] if inner_only else list(topo.ids)
    failed = int(rng.choice(pool or list(topo.ids)))
    ours = recover(topo, pos, failed, r_c=sc.r_c, v_max=speed)
    direct = sum(
        float(np.hypot(ours.direct.dest[u][0] - p[0], ours.direct.dest[u][1] - p[1]))
        for u, p in ours.direct.start.items()
    )
    out = {"tpmp": (ours.distance, ours.delay), "tpmp-direct": (direct, ours.direct.t_move)}
    for until in ("connected", "relinked"):
        c = c3run(topo, pos, failed, r_c=sc.r_c, v_max=speed, until=until)  # type: ignore[arg-type]
        out[f"c3run-{until}"] = (c.distance, c.delay)
    return out


def main(sizes: Sequence[int], seeds: int, *, speed: float = 20.0, inner_only: bool = True) -> None:
    """Print one row per swarm size, then the reductions against C3RUN (relinked)."""
    t0 = time.perf_counter()
    print(f"failing UAV: random {'inner' if inner_only else 'any'}; {seeds} seeds; {speed:g} m/s")
    print(f"{'K':>4}  " + "  ".join(f"{c + ' m':>20} {c + ' s':>20}" for c in COLUMNS))
    totals: dict[str, list[float]] = {c: [0.0, 0.0] for c in COLUMNS}
    for size in sizes:
        rows = [run(size, s, speed=speed, inner_only=inner_only) for s in range(seeds)]
        means = {
            c: (np.mean([r[c][0] for r in rows]), np.mean([r[c][1] for r in rows])) for c in COLUMNS
        }
        for c in COLUMNS:
            totals[c][0] += float(means[c][0])
            totals[c][1] += float(means[c][1])
        print(
            f"{size:>4}  "
            + "  ".join(f"{means[c][0]:>20.1f} {means[c][1]:>20.2f}" for c in COLUMNS)
        )
    for ours in ("tpmp", "tpmp-direct"):
        for base in ("c3run-relinked", "c3run-connected"):
            d = [
                100 * (1 - totals[ours][i] / totals[base][i]) if totals[base][i] else float("nan")
                for i in (0, 1)
            ]
            print(
                f"{ours} vs {base}: distance {-d[0]:+.1f} %, delay {-d[1]:+.1f} % "
                "(mean over sizes; paper: -50.4 %, -8.3 %)"
            )
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 80, 100])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--speed", type=float, default=20.0, help="m/s")
    parser.add_argument("--any", action="store_true", help="let leaves fail too")
    args = parser.parse_args()
    main(args.sizes, args.seeds, speed=args.speed, inner_only=not args.any)

"""``tpmp experiment recovery``: topology recovery against C3RUN (paper §7.5, Fig. 19).

For each swarm size, the scenario of every area (:func:`experiments.scenario.generate`,
the same seeds as ``tpmp experiment coverage``) loses one UAV drawn by a
seeded RNG; by default among the inner UAVs (degree ≥ 2), since a leaf's
departure needs no motion under either algorithm. We measure the cumulative
moving distance and the recovery delay of TPMP's recovery (Alg. 5, stepwise;
and ``TPMP-direct``, the same end reached by one straight ULMC plan) and of
C3RUN under both of our readings of its stop rule
(:mod:`planner.baselines.c3run`).

Outputs in ``--out``: ``runs.csv`` (one row per size, area and method),
``summary.csv`` (means per size), ``comparison.csv`` (reductions against each
C3RUN reading, over all instances, beside the paper's −50.4 % and −8.3 %) and
``fig19_recovery.png``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

METHODS = ("TPMP", "TPMP-direct", "C3RUN-connected", "C3RUN-relinked")

PAPER = {"distance": -50.409, "delay": -8.301}
"""The paper's reductions of TPMP against C3RUN, in %, over all sizes."""


@dataclass(frozen=True, slots=True)
class Job:
    """One failure: the scenario of (size, area) loses one UAV."""

    size: int
    area: int
    seed: int
    speed: float
    inner_only: bool


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp experiment recovery``."""
    p.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 80, 100], help="swarm sizes")
    p.add_argument("--areas", type=int, default=25, help="scenarios (one failure each) per size")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--out", default="results/recovery", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="area i uses scenario seed SEED + i")
    p.add_argument("--speed", type=float, default=20.0, help="UAV speed, m/s")
    p.add_argument("--any", action="store_true", help="let leaves fail too")


def run_job(job: Job) -> list[dict[str, Any]]:
    """Distance (m) and delay (s) of every method for one scenario and one failure."""
    from experiments.scenario import generate
    from planner import recover
    from planner.baselines import c3run

    sc = generate(job.size, 0, job.seed + job.area)
    topo, pos = sc.topology, sc.positions
    rng = np.random.default_rng([job.seed + job.area, job.size])
    pool = [u for u in topo.ids if topo.degree(u) >= 2] if job.inner_only else list(topo.ids)
    failed = int(rng.choice(pool or list(topo.ids)))
    ours = recover(topo, pos, failed, r_c=sc.r_c, v_max=job.speed)
    direct = sum(
        float(np.hypot(ours.direct.dest[u][0] - p[0], ours.direct.dest[u][1] - p[1]))
        for u, p in ours.direct.start.items()
    )
    found = {"TPMP": (ours.distance, ours.delay), "TPMP-direct": (direct, ours.direct.t_move)}
    for until in ("connected", "relinked"):
        c = c3run(topo, pos, failed, r_c=sc.r_c, v_max=job.speed, until=until)  # type: ignore[arg-type]
        found[f"C3RUN-{until}"] = (c.distance, c.delay)
    base = {"size": job.size, "area": job.area, "failed": failed, "degree": topo.degree(failed)}
    return [
        {**base, "method": m, "distance_m": found[m][0], "delay_s": found[m][1]} for m in METHODS
    ]


def _mean(rows: list[dict[str, Any]], method: str, key: str, size: int | None = None) -> float:
    vals = [r[key] for r in rows if r["method"] == method and (size is None or r["size"] == size)]
    return float(np.mean(vals)) if vals else float("nan")


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean distance and delay per (size, method)."""
    return [
        {
            "size": s,
            "method": m,
            "distance_m": round(_mean(rows, m, "distance_m", s), 3),
            "delay_s": round(_mean(rows, m, "delay_s", s), 3),
        }
        for s in sorted({r["size"] for r in rows})
        for m in METHODS
    ]


def compare(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """TPMP's reductions against each C3RUN reading over every instance, beside the paper's."""
    out = []
    for ours in ("TPMP", "TPMP-direct"):
        for base in ("C3RUN-connected", "C3RUN-relinked"):
            for key, name in (("distance_m", "distance"), ("delay_s", "delay")):
                b = _mean(rows, base, key)
                v = 100.0 * (_mean(rows, ours, key) / b - 1.0) if b > 0 else float("nan")
                out.append(
                    {
                        "metric": f"{name} {ours} vs {base} (%)",
                        "ours": round(v, 3) if not np.isnan(v) else "",
                        "paper": PAPER[name],
                    }
                )
    return out


def plot(rows: list[dict[str, Any]], out: Path) -> Path:
    """Fig. 19: distance and delay per size, one hatched bar per method."""
    from experiments._plots import grouped_bars

    sizes = sorted({r["size"] for r in rows})
    path = out / "fig19_recovery.png"
    grouped_bars(
        path,
        sizes,
        [
            (title, ylabel, {m: [_mean(rows, m, key, s) for s in sizes] for m in METHODS})
            for key, ylabel, title in (
                ("distance_m", "metres", "Cumulative moving distance"),
                ("delay_s", "seconds", "Recovery delay"),
            )
        ],
    )
    return path


def run(args: argparse.Namespace) -> int:
    """Run every (size, area), write CSVs and the figure, print the comparison."""
    from experiments._runner import run_jobs, write_csv

    t0 = time.perf_counter()
    out = Path(args.out)
    jobs = [
        Job(s, a, args.seed, args.speed, not args.any)
        for s in args.sizes
        for a in range(args.areas)
    ]
    rows = [r for rs in run_jobs(run_job, jobs, workers=args.workers, desc="recovery") for r in rs]
    write_csv(out / "runs.csv", rows)
    summary = summarise(rows)
    write_csv(out / "summary.csv", summary)
    comparison = compare(rows)
    write_csv(out / "comparison.csv", comparison)
    plot(rows, out)
    print(f"failing UAV: random {'any' if args.any else 'inner'}; {args.areas} areas; "
          f"{args.speed:g} m/s")  # fmt: skip
    print(f"{'K':>4} {'method':<16} {'distance m':>11} {'delay s':>8}")
    for e in summary:
        print(f"{e['size']:>4} {e['method']:<16} {e['distance_m']:>11} {e['delay_s']:>8}")
    for c in comparison:
        print(f"{c['metric']:<46} ours {c['ours']:>9}  paper {c['paper']:>8}")
    print(f"wrote {out}/ ({len(jobs)} failures, {time.perf_counter() - t0:.0f} s)")
    return 0

"""``tpmp experiment coverage``: TPMP against the §7.3 baselines (paper Figs. 11-14).

Every (swarm size, area) pair is one scenario from
:func:`experiments.scenario.generate`, seeded by the area, so every algorithm
sees the same targets, order, initial positions and topology, and, for one
area, every size sees the same targets (the map is drawn before the swarm).
The online algorithms (TPMP-fixed, TPMP-recfg, RAND-fixed, STBA) run through
:func:`experiments.online.simulate`; the offline ones (MC-fixed, EXP, STAR)
only have a final coverage. One run is one (size, area, algorithm); runs go to
worker processes.

Outputs in ``--out``: ``runs.csv`` (one row per run), ``rounds.csv`` (online
coverage per round), ``summary.csv`` (means per size and algorithm),
``comparison.csv`` (the paper's headline ratios, ours beside theirs) and the
figures ``fig11_average_coverage.png``, ``fig12_online_coverage.png``,
``fig13_coverage_time.png``, ``fig14_final_coverage.png``.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ONLINE = {"TPMP-fixed": "tpmp", "TPMP-recfg": "recfg", "RAND-fixed": "rand", "STBA": "stba"}
"""Online algorithm -> :func:`experiments.online.simulate`'s ``algorithm``."""

OFFLINE = ("MC-fixed", "EXP", "STAR")
"""Offline baselines: a deployment (or its expectation) for all targets at once."""

ALGORITHMS = (*ONLINE, *OFFLINE)

AREA_SIDE_M = 1000.0
"""Side of the square area (the paper's 1 km); EXP's sampling area is its square."""

PAPER: dict[str, float] = {
    "AC TPMP-fixed vs RAND-fixed (%)": 36.649,
    "AC TPMP-recfg vs RAND-fixed (%)": 209.804,
    "AC TPMP-recfg / STBA (%)": 92.133,
    "coverage time TPMP-fixed (s)": 5.326,
    "coverage time TPMP-recfg (s)": 6.374,
    "coverage time TPMP-fixed vs best other online (%)": -49.204,
    "coverage time TPMP-recfg vs best other online (%)": -39.208,
    "final coverage TPMP-recfg vs STBA (%)": 3.728,
    "final coverage TPMP-recfg vs EXP (%)": 75.379,
    "final coverage TPMP-recfg vs MC-fixed (%)": 87.186,
    "final coverage TPMP-recfg vs RAND-fixed (%)": 142.127,
    "final coverage TPMP-recfg vs STAR (%)": 145.518,
}
"""The paper's §7.3 numbers, averaged over all its instances."""


@dataclass(frozen=True, slots=True)
class Job:
    """One run: an algorithm on the scenario of (size, area)."""

    size: int
    area: int
    algorithm: str
    n_targets: int
    seed: int
    mip_time_limit_s: float
    recfg_every: int
    recfg_method: str


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp experiment coverage``."""
    p.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 80, 100], help="swarm sizes")
    p.add_argument("--areas", type=int, default=25, help="areas (scenarios) per size")
    p.add_argument("--targets", type=int, default=50, help="targets per area")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--out", default="results/coverage", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="area i uses scenario seed SEED + i")
    p.add_argument(
        "--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS), metavar="ALG"
    )
    p.add_argument("--mip-time-limit", type=float, default=60.0, help="MC-fixed, s per run")
    p.add_argument("--recfg-every", type=int, default=10, help="TPMP-recfg: covered targets")
    p.add_argument("--recfg-method", choices=("shrink", "solver"), default="shrink")


def run_job(job: Job) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One run's row and its per-round online coverage."""
    from experiments.online import simulate
    from experiments.scenario import generate
    from planner.baselines import expected_coverage, mc_fixed, star

    sc = generate(job.size, job.n_targets, job.seed + job.area, size_m=AREA_SIDE_M)
    targets = {t.id: (t.x, t.y) for t in sc.targets}
    key: dict[str, Any] = {"size": job.size, "area": job.area, "algorithm": job.algorithm}
    row = dict(key)
    rounds: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    if job.algorithm in ONLINE:
        res = simulate(
            sc,
            algorithm=ONLINE[job.algorithm],
            seed=job.seed + job.area,
            recfg_every=job.recfg_every,
            recfg_method=job.recfg_method,  # type: ignore[arg-type]
        )
        m = res.metrics
        row |= {
            "average_coverage": m["average_coverage"],
            "coverage_time_s": m["mean_coverage_time"],
            "flight_time_s": m["mean_flight_time"],
            "final_coverage": m["final_coverage"],
            "given_up": m["given_up"],
            "reconfigurations": m["reconfigurations"],
        }
        rounds = [
            {**key, "round": k + 1, "online_coverage": ph["online"]}
            for k, ph in enumerate(res.phases)
        ]
    elif job.algorithm == "MC-fixed":
        mc = mc_fixed(
            sc.topology, targets, r_s=sc.r_s, r_c=sc.r_c, time_limit_s=job.mip_time_limit_s
        )
        row |= {
            "final_coverage": len(mc.covered),
            "mip_bound": mc.bound,
            "mip_gap": mc.gap,
            "mip_optimal": mc.optimal,
        }
    elif job.algorithm == "EXP":
        row["final_coverage"] = expected_coverage(
            sc.topology, len(targets), r_s=sc.r_s, r_c=sc.r_c, area_m2=AREA_SIDE_M**2
        )
    else:
        row["final_coverage"] = len(star(targets, job.size, r_s=sc.r_s, r_c=sc.r_c).covered)
    row["wall_s"] = time.perf_counter() - t0
    return row, rounds


def _mean(rows: list[dict[str, Any]], algorithm: str, key: str, size: int | None = None) -> float:
    vals = [
        float(r[key])
        for r in rows
        if r["algorithm"] == algorithm and (size is None or r["size"] == size) and key in r
    ]
    return float(np.mean(vals)) if vals else float("nan")


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Means over areas per (size, algorithm)."""
    keys = ("average_coverage", "coverage_time_s", "flight_time_s", "final_coverage",
            "reconfigurations", "mip_gap", "wall_s")  # fmt: skip
    out = []
    for size in sorted({r["size"] for r in rows}):
        for alg in ALGORITHMS:
            if any(r["algorithm"] == alg and r["size"] == size for r in rows):
                entry: dict[str, Any] = {"size": size, "algorithm": alg}
                for k in keys:
                    v = _mean(rows, alg, k, size)
                    if not np.isnan(v):
                        entry[k] = round(v, 3)
                out.append(entry)
    return out


def compare(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's headline ratios over every instance, ours beside theirs."""

    def pct(a: float, b: float) -> float:
        return 100.0 * (a / b - 1.0)

    ac = {a: _mean(rows, a, "average_coverage") for a in ONLINE}
    ct = {a: _mean(rows, a, "coverage_time_s") for a in ONLINE}
    fc = {a: _mean(rows, a, "final_coverage") for a in ALGORITHMS}
    ours = {
        "AC TPMP-fixed vs RAND-fixed (%)": pct(ac["TPMP-fixed"], ac["RAND-fixed"]),
        "AC TPMP-recfg vs RAND-fixed (%)": pct(ac["TPMP-recfg"], ac["RAND-fixed"]),
        "AC TPMP-recfg / STBA (%)": 100.0 * ac["TPMP-recfg"] / ac["STBA"],
        "coverage time TPMP-fixed (s)": ct["TPMP-fixed"],
        "coverage time TPMP-recfg (s)": ct["TPMP-recfg"],
        "coverage time TPMP-fixed vs best other online (%)": pct(
            ct["TPMP-fixed"], min(ct["STBA"], ct["RAND-fixed"])
        ),
        "coverage time TPMP-recfg vs best other online (%)": pct(
            ct["TPMP-recfg"], min(ct["STBA"], ct["RAND-fixed"])
        ),
    }
    for other in ("STBA", "EXP", "MC-fixed", "RAND-fixed", "STAR"):
        ours[f"final coverage TPMP-recfg vs {other} (%)"] = pct(fc["TPMP-recfg"], fc[other])
    return [
        {"metric": k, "ours": round(v, 3) if not np.isnan(v) else "", "paper": PAPER[k]}
        for k, v in ours.items()
    ]


def plot(rows: list[dict[str, Any]], rounds: list[dict[str, Any]], out: Path) -> list[Path]:
    """Figs. 11-14 from the runs; returns the files written."""
    from experiments._plots import grouped_bars, round_lines

    sizes = sorted({r["size"] for r in rows})
    present = [a for a in ALGORITHMS if any(r["algorithm"] == a for r in rows)]
    online = [a for a in present if a in ONLINE]
    paths = []

    def series(algs: list[str], key: str) -> dict[str, list[float]]:
        return {a: [_mean(rows, a, key, s) for s in sizes] for a in algs}

    for name, algs, key, ylabel, title in (
        ("fig11_average_coverage.png", online, "average_coverage", "targets", "Average coverage"),
        ("fig13_coverage_time.png", online, "coverage_time_s", "seconds",
         "Average time of covering each new target (20 m/s)"),
        ("fig14_final_coverage.png", present, "final_coverage", "targets", "Final coverage"),
    ):  # fmt: skip
        grouped_bars(out / name, sizes, [(title, ylabel, series(algs, key))])
        paths.append(out / name)
    per_round: dict[tuple[int, str, int], list[float]] = defaultdict(list)
    for r in rounds:
        per_round[(r["size"], r["algorithm"], r["round"])].append(r["online_coverage"])
    panels: dict[int, dict[str, list[float]]] = {}
    for s in sizes:
        panels[s] = {}
        for a in online:
            n = max((k for (sz, al, k) in per_round if sz == s and al == a), default=0)
            panels[s][a] = [float(np.mean(per_round[(s, a, k)])) for k in range(1, n + 1)]
    round_lines(out / "fig12_online_coverage.png", panels, ylabel="covered targets",
                title="Online coverage per round")  # fmt: skip
    paths.append(out / "fig12_online_coverage.png")
    return paths


def run(args: argparse.Namespace) -> int:
    """Run every (size, area, algorithm), write CSVs and figures, print the comparison."""
    from experiments._runner import run_jobs, write_csv

    t0 = time.perf_counter()
    out = Path(args.out)
    jobs = [
        Job(s, a, alg, args.targets, args.seed, args.mip_time_limit, args.recfg_every,
            args.recfg_method)
        for s in args.sizes
        for a in range(args.areas)
        for alg in args.algorithms
    ]  # fmt: skip
    # MC-fixed runs to its time limit: start those first so they do not trail at the end.
    jobs.sort(key=lambda j: j.algorithm != "MC-fixed")
    results = run_jobs(run_job, jobs, workers=args.workers, desc="coverage")
    rows = sorted((r for r, _ in results), key=lambda r: (r["size"], r["area"], r["algorithm"]))
    rounds = [x for _, rs in results for x in rs]
    write_csv(out / "runs.csv", rows)
    write_csv(out / "rounds.csv", rounds)
    summary = summarise(rows)
    write_csv(out / "summary.csv", summary)
    comparison = compare(rows) if set(ALGORITHMS) <= set(args.algorithms) else []
    if comparison:
        write_csv(out / "comparison.csv", comparison)
    plot(rows, rounds, out)
    print(f"{'K':>4} {'algorithm':<11} {'AC':>7} {'cov. s':>7} {'flight s':>8} {'final':>6}")
    for e in summary:
        print(
            f"{e['size']:>4} {e['algorithm']:<11} {e.get('average_coverage', ''):>7} "
            f"{e.get('coverage_time_s', ''):>7} {e.get('flight_time_s', ''):>8} "
            f"{e['final_coverage']:>6}"
        )
    for c in comparison:
        print(f"{c['metric']:<52} ours {c['ours']:>9}  paper {c['paper']:>8}")
    print(f"wrote {out}/ ({len(jobs)} runs, {time.perf_counter() - t0:.0f} s)")
    return 0

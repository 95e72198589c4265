"""``tpmp experiment network``: §7.4 in ns-3 — the calibration, Fig. 15, Fig. 18, Figs. 16-17.

Jobs are independent simulations, run in worker processes (ns-3 imports once
per worker; a fatal ns-3 error only takes its worker down). Each job rebuilds
its scenario and motion from the seed (cheap and deterministic), so the three
protocols of one (size, seed, motion) share exactly the same motion and
traffic. Rows are appended to CSV as jobs finish, so an interrupted run keeps
what it has.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from experiments.network.motion import pair_count, traffic, waypoints

__all__ = ["MOTIONS", "Job", "add_arguments", "run", "run_job"]

MOTIONS = ("tpmp-fixed", "rand-fixed")
"""Motion sources: tpmp's online planner with KMA roots, or with random roots (§7.3)."""

LABELS = {"tpmp-fixed": "TPMP-fixed", "rand-fixed": "RAND-fixed"}
"""Paper-style names of the motion sources."""

SWEEP_RATES_KBPS = (0.5, 1.0, 2.0, 4.0)
"""Data rates of Figs. 16-17."""

SWEEP_MODELS = ("log-distance", "los", "two-ray", "nlos")
"""Channel models of Figs. 16-17."""


@dataclass(frozen=True, slots=True)
class Job:
    """One simulation: the swarm, its motion and traffic, the protocol and the channel."""

    size: int
    seed: int
    motion: str
    protocol: str
    duration_s: float = 100.0
    n_targets: int = 50
    rate_kbps: float = 3.5
    model: str = "log3-friis"

    def cost(self) -> float:
        """A rough relative cost (events grow about as K^2.5), to start the longest first."""
        return self.size**2.5 * self.duration_s * (1.5 if self.protocol == "static" else 1.0)


def _motion(size: int, seed: int, motion: str, n_targets: int) -> tuple[Any, dict]:
    """The scenario and per-UAV trajectories of ``motion`` on the seeded scenario."""
    from experiments.online import simulate
    from experiments.scenario import generate

    scenario = generate(size, n_targets, seed)
    algorithm = {"tpmp-fixed": "tpmp", "rand-fixed": "rand"}[motion]
    return scenario, simulate(scenario, algorithm=algorithm, seed=seed).trajectories


def run_job(job: Job) -> dict[str, Any]:
    """Simulate ``job`` and return its CSV row plus the next-hop distance histogram."""
    from experiments.network.analysis import table_stats
    from experiments.network.sim import Channel, NetworkRun, run_network

    scenario, traj = _motion(job.size, job.seed, job.motion, job.n_targets)
    wps = {u: waypoints(tr, job.duration_s) for u, tr in traj.items()}
    ids = sorted(wps)
    flows = traffic(ids, pair_count(len(ids)), job.duration_s, rng=np.random.default_rng(job.seed))
    tables = scenario.topology.routing_tables() if job.protocol == "static" else None
    spec = NetworkRun(
        job.protocol, wps, flows, tables,
        duration_s=job.duration_s, data_rate_kbps=job.rate_kbps,
        channel=Channel.matched(job.model), run=job.seed,
    )  # fmt: skip
    st = run_network(spec)
    ts = table_stats(st.snapshots, wps, on_demand=job.protocol == "aodv")
    row: dict[str, Any] = {
        "size": job.size,
        "seed": job.seed,
        "motion": job.motion,
        "protocol": job.protocol,
        "model": job.model,
        "rate_kbps": job.rate_kbps,
        "duration_s": job.duration_s,
        "flows": len(flows),
        "tx": st.tx_packets,
        "rx": st.rx_packets,
        "loss": 1.0 - st.rx_packets / st.tx_packets if st.tx_packets else math.nan,
        "delay_ms": st.delay_sum_s / st.rx_packets * 1e3 if st.rx_packets else math.nan,
        "mean_hops": 1.0 + st.forwarded / st.rx_packets if st.rx_packets else math.nan,
        "entries": ts.entries,
        "mean_next_hop_m": ts.distance_sum_m / ts.entries if ts.entries else math.nan,
        "max_next_hop_m": ts.max_distance_m,
        **{f"beyond_{int(t)}m": ts.beyond[t] for t in ts.beyond},
        "routes_checked": ts.checked,
        "cyclic": ts.cyclic,
        "missing": ts.missing,
        "wall_s": round(st.wall_s, 1),
    }
    return {"row": row, "histogram": ts.histogram}


def _calibration_job(args: tuple[float, float]) -> dict[str, Any]:
    from experiments.network.sim import Channel, run_calibration

    d, duration = args
    tx, rx = run_calibration(d, duration, Channel())
    return {"distance_m": d, "sent": tx, "received": rx, "loss": 1.0 - rx / tx if tx else math.nan}


def _pool_map(
    fn: Callable[[Any], dict[str, Any]],
    items: Sequence[Any],
    workers: int,
    desc: str,
    on_result: Callable[[dict[str, Any]], None],
) -> int:
    """Run ``fn`` over ``items`` in ``workers`` processes with a progress bar; count failures."""
    from tqdm import tqdm

    failed = 0
    ctx = get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(fn, it): it for it in items}
        with tqdm(total=len(items), desc=desc, unit="sim", file=sys.stderr) as bar:
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except BrokenProcessPool:
                    tqdm.write(f"worker died (ns-3 abort?) running {futures[fut]}", sys.stderr)
                    failed += 1
                else:
                    on_result(res)
                    if "row" in res:
                        r = res["row"]
                        tqdm.write(
                            f"K={r['size']} seed={r['seed']} {r['motion']}[{r['protocol']}]"
                            f" {r['model']} {r['rate_kbps']}kbps: loss {r['loss']:.3f},"
                            f" delay {r['delay_ms']:.1f} ms, {r['wall_s']} s",
                            sys.stderr,
                        )
                bar.update()
    return failed


class _CsvSink:
    """Append rows to a CSV file as they arrive, writing the header with the first."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.unlink(missing_ok=True)
        self.rows: list[dict[str, Any]] = []

    def add(self, row: dict[str, Any]) -> None:
        """Append ``row`` to the file and keep it."""
        new = not self.path.exists()
        with self.path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        self.rows.append(row)


def _write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    rows = list(rows)
    if not rows:
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _jobs(args: argparse.Namespace) -> list[Job]:
    jobs = [
        Job(k, s, m, p, duration_s=args.duration, n_targets=args.targets)
        for k in args.sizes
        for s in range(args.seed, args.seed + args.runs)
        for m in args.motions
        for p in args.protocols
    ]
    if args.sweep:
        jobs += [
            Job(
                50,
                s,
                "tpmp-fixed",
                p,
                duration_s=args.duration,
                n_targets=args.targets,
                rate_kbps=rate,
                model=model,
            )
            for s in range(args.seed, args.seed + args.sweep_runs)
            for model in SWEEP_MODELS
            for rate in SWEEP_RATES_KBPS
            for p in args.protocols
        ]
    return sorted(jobs, key=Job.cost, reverse=True)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tpmp experiment network``."""
    p.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 80, 100], help="swarm sizes K")
    p.add_argument("--runs", type=int, default=1, help="seeds per size (default 1)")
    p.add_argument("--seed", type=int, default=1, help="first seed (default 1)")
    p.add_argument("--out", default="results/network", help="output folder")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--duration", type=float, default=100.0, help="simulated seconds (default 100)")
    p.add_argument("--targets", type=int, default=50, help="targets per scenario (default 50)")
    p.add_argument("--motions", nargs="+", choices=MOTIONS, default=list(MOTIONS))
    p.add_argument("--protocols", nargs="+", choices=("static", "olsr", "aodv"),
                   default=["static", "olsr", "aodv"])  # fmt: skip
    p.add_argument("--no-calibration", action="store_true", help="skip the Fig. 10b calibration")
    p.add_argument(
        "--calibration-s", type=float, default=1000.0,
        help="simulated seconds per calibration distance (default 1000, as the paper)",
    )  # fmt: skip
    p.add_argument("--calibration-step", type=float, default=1.0, help="metres (default 1)")
    p.add_argument("--sweep", action="store_true", help="also run Figs. 16-17 at K = 50")
    p.add_argument("--sweep-runs", type=int, default=1, help="seeds for the sweep (default 1)")


def run(args: argparse.Namespace) -> int:
    """Run the chosen parts, write CSVs and plots under ``--out``, print the summary."""
    from experiments.network.analysis import BIN_M, summarize
    from experiments.network.plots import plot_calibration, plot_distances, plot_network, plot_sweep

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    if not args.no_calibration:
        n = round(100.0 / args.calibration_step)
        dists = [50.0 + i * args.calibration_step for i in range(n + 1)]
        cal = _CsvSink(out / "calibration.csv")
        failed += _pool_map(
            _calibration_job, [(d, args.calibration_s) for d in dists], args.workers,
            "calibration", cal.add,
        )  # fmt: skip
        rows = sorted(cal.rows, key=lambda r: r["distance_m"])
        _write_csv(out / "calibration.csv", rows)
        plot_calibration(rows, out / "calibration.png")
    jobs = _jobs(args)
    runs = _CsvSink(out / "runs.csv")
    hist: dict[tuple[int, str, str, str, float], dict[int, int]] = {}

    def take(res: dict[str, Any]) -> None:
        r = res["row"]
        runs.add(r)
        h = hist.setdefault((r["size"], r["motion"], r["protocol"], r["model"], r["rate_kbps"]), {})
        for b, c in res["histogram"].items():
            h[b] = h.get(b, 0) + c

    failed += _pool_map(run_job, jobs, args.workers, "network", take)
    main = [r for r in runs.rows if r["model"] == "log3-friis" and r["rate_kbps"] == 3.5]
    keys = ["size", "motion", "protocol"]
    summary = sorted(summarize(main, keys), key=lambda r: tuple(r[k] for k in keys))
    _write_csv(out / "summary.csv", summary)
    _write_csv(
        out / "distances.csv",
        (
            {
                "size": k[0],
                "motion": k[1],
                "protocol": k[2],
                "model": k[3],
                "rate_kbps": k[4],
                "bin_lo_m": b * BIN_M,
                "count": c,
            }
            for k, h in sorted(hist.items())
            for b, c in sorted(h.items())
        ),
    )
    if main:
        plot_network(summary, out / "network.png")
        plot_distances(
            {k[1:3]: h for k, h in hist.items() if k[3] == "log3-friis" and k[4] == 3.5},
            out / "distances.png",
        )
    sweep = [r for r in runs.rows if r["model"] != "log3-friis"]
    if sweep:
        sk = ["model", "rate_kbps", "protocol"]
        sweep_summary = sorted(summarize(sweep, sk), key=lambda r: tuple(r[k] for k in sk))
        _write_csv(out / "sweep.csv", sweep_summary)
        plot_sweep(sweep_summary, out / "sweep.png")
    for r in summary:
        label = f"{LABELS[r['motion']]}[{r['protocol'].upper()}]"
        print(f"K={r['size']:<4} {label:<22} runs {r['runs']:<3} loss {100 * r['loss']:6.2f} %"
              f"  delay {r['delay_ms']:8.2f} ms")  # fmt: skip
    print(f"wrote {out}/")
    if failed:
        print(f"tpmp: error: {failed} simulation(s) failed", file=sys.stderr)
        return 1
    return 0

"""``tpmp experiment network``: §7.4 in ns-3 — the calibration, Fig. 15, Fig. 18, Figs. 16-17.

Jobs are independent simulations, run in worker processes (ns-3 imports once
per worker; a fatal ns-3 error only takes its worker down). Each job rebuilds
its scenario and motion from the seed (cheap and deterministic), so the three
protocols of one (size, seed, motion) share exactly the same motion and
traffic. Rows are appended to CSV as jobs finish, so an interrupted run keeps
what it has.

Outputs in ``--out``: ``calibration.csv``/``.png`` (Fig. 10b), ``runs.csv``
(one row per simulation), ``summary.csv`` (per size and method),
``overall.csv`` (all sizes pooled), ``by_protocol.csv``, ``comparison.csv``
(the paper's §7.4 numbers beside ours), ``distances.csv`` (next-hop distance
histograms), ``network.png`` (Fig. 15), ``distances.png`` (Fig. 18) and, with
``--sweep``, ``sweep.csv``/``.png`` (Figs. 16-17).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from experiments.network.analysis import BIN_M
from experiments.network.motion import packets_offered, pair_count, traffic, waypoints
from experiments.network.sim import Channel

__all__ = ["MOTIONS", "Job", "add_arguments", "run", "run_job"]

MOTIONS = {"tpmp-fixed": "tpmp", "tpmp-recfg": "recfg", "stba": "stba", "rand-fixed": "rand"}
"""Motion source -> :func:`experiments.online.simulate`'s algorithm (§7.3)."""

NO_TOPOLOGY = ("stba",)
"""Motions that keep no topology, hence have no static routing (§7.4)."""

DEFAULT_MODEL = "log3-friis"
"""The paper's channel chain (§7.2), used everywhere but the sweep."""

DEFAULT_RATE = 3.5
"""kbps per flow (§7.4)."""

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
    rate_kbps: float = DEFAULT_RATE
    model: str = DEFAULT_MODEL
    radio: Channel = field(default_factory=Channel)
    """Power, rate and retries; ``model`` is re-matched to :attr:`model` (Figs. 16-17)."""

    def cost(self) -> float:
        """A rough relative cost (events grow about as K^2.5), to start the longest first."""
        return self.size**2.5 * self.duration_s * (1.5 if self.protocol == "static" else 1.0)


def _motion(size: int, seed: int, motion: str, n_targets: int) -> Any:
    """The online simulation of ``motion`` on the seeded scenario: trajectories and topologies."""
    from experiments.online import simulate
    from experiments.scenario import generate

    return simulate(generate(size, n_targets, seed), algorithm=MOTIONS[motion], seed=seed)


def run_job(job: Job) -> dict[str, Any]:
    """Simulate ``job`` and return its CSV row plus the next-hop distance histogram."""
    from experiments.network.analysis import table_stats
    from experiments.network.sim import PACKET_BYTES, NetworkRun, run_network

    sim = _motion(job.size, job.seed, job.motion, job.n_targets)
    wps = {u: waypoints(tr, job.duration_s) for u, tr in sim.trajectories.items()}
    ids = sorted(wps)
    flows = traffic(ids, pair_count(len(ids)), job.duration_s, rng=np.random.default_rng(job.seed))
    tables = [(t, g.routing_tables()) for t, g in sim.topologies if t < job.duration_s]
    spec = NetworkRun(
        job.protocol, wps, flows, tables,
        duration_s=job.duration_s, data_rate_kbps=job.rate_kbps,
        channel=job.radio.matched(job.model),
        run=job.seed,
    )  # fmt: skip
    st = run_network(spec)
    offered = packets_offered(flows, job.rate_kbps, PACKET_BYTES)
    ts = table_stats(st.snapshots, wps, on_demand=job.protocol == "aodv")
    row: dict[str, Any] = {
        "size": job.size,
        "seed": job.seed,
        "motion": job.motion,
        "protocol": job.protocol,
        "model": job.model,
        "tx_power_dbm": job.radio.tx_power_dbm,
        "data_mode": job.radio.data_mode,
        "retry_limit": job.radio.frame_retry_limit,
        "rate_kbps": job.rate_kbps,
        "duration_s": job.duration_s,
        "flows": len(flows),
        "switches": len(tables) - 1 if tables else 0,
        "offered": offered,
        "tx": st.tx_packets,
        "rx": st.rx_packets,
        "loss": 1.0 - st.rx_packets / offered if offered else math.nan,
        "delay_ms": st.delay_sum_s / st.rx_packets * 1e3 if st.rx_packets else math.nan,
        "mean_hops": 1.0 + st.forwarded / st.rx_packets if st.rx_packets else math.nan,
        **{f"drop_{k}": n for k, n in st.dropped.items()},
        "entries": ts.entries,
        "mean_next_hop_m": ts.distance_sum_m / ts.entries if ts.entries else math.nan,
        "max_next_hop_m": ts.max_distance_m,
        **{f"beyond_{int(t)}m": ts.beyond[t] for t in ts.beyond},
        "routes_checked": ts.checked,
        "cyclic": ts.cyclic,
        "missing": ts.missing,
        "routes_at_source": ts.checked_at_source,
        "cyclic_at_source": ts.cyclic_at_source,
        "missing_at_source": ts.missing_at_source,
        "wall_s": round(st.wall_s, 1),
    }
    return {"row": row, "histogram": ts.histogram}


def _calibration_job(args: tuple[float, float, Channel]) -> dict[str, Any]:
    from experiments.network.sim import run_calibration

    d, duration, radio = args
    tx, rx = run_calibration(d, duration, radio)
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


def _radio(args: argparse.Namespace) -> Channel:
    return Channel(
        tx_power_dbm=args.tx_power_dbm,
        data_mode=args.data_mode,
        frame_retry_limit=args.frame_retry_limit,
    )


def _jobs(args: argparse.Namespace) -> list[Job]:
    jobs = [
        Job(
            k,
            s,
            m,
            p,
            duration_s=args.duration,
            n_targets=args.targets,
            radio=_radio(args),
        )
        for k in args.sizes
        for s in range(args.seed, args.seed + args.runs)
        for m in args.motions
        for p in args.protocols
        if not (m in NO_TOPOLOGY and p == "static")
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
                radio=_radio(args),
            )
            for s in range(args.seed, args.seed + args.sweep_runs)
            for model in SWEEP_MODELS
            for rate in SWEEP_RATES_KBPS
            for p in args.protocols
        ]
    return sorted(jobs, key=Job.cost, reverse=True)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tpmp experiment network``."""
    p.add_argument(
        "--sizes", type=int, nargs="*", default=[25, 50, 80, 100],
        help="swarm sizes K for Figs. 15 and 18 (none: only the calibration and the sweep)",
    )  # fmt: skip
    p.add_argument("--runs", type=int, default=1, help="seeds per size (default 1)")
    p.add_argument("--seed", type=int, default=1, help="first seed (default 1)")
    p.add_argument("--out", default="results/network", help="output folder")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--duration", type=float, default=100.0, help="simulated seconds (default 100)")
    p.add_argument("--targets", type=int, default=50, help="targets per scenario (default 50)")
    p.add_argument(
        "--motions", nargs="+", choices=list(MOTIONS), default=["tpmp-fixed", "tpmp-recfg", "stba"],
        help="motion sources (default: the paper's TPMP-fixed, TPMP-recfg, STBA)",
    )  # fmt: skip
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
    radio = Channel()
    p.add_argument("--tx-power-dbm", type=float, default=radio.tx_power_dbm,
                   help=f"transmit power (default {radio.tx_power_dbm})")  # fmt: skip
    p.add_argument("--data-mode", default=radio.data_mode,
                   help=f"802.11b rate of all but ACKs (default {radio.data_mode})")  # fmt: skip
    p.add_argument("--frame-retry-limit", type=int, default=radio.frame_retry_limit,
                   help=f"MAC retries per frame (default {radio.frame_retry_limit})")  # fmt: skip
    p.add_argument(
        "--replot", nargs="+", metavar="DIR",
        help="simulate nothing: merge runs.csv and distances.csv of earlier --out folders",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Run the chosen parts, write CSVs and plots under ``--out``, print the summary."""
    from experiments.network.plots import plot_calibration

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        rows, hist = _read_runs([Path(d) for d in args.replot])
        _report(out, rows, hist)
        return 0
    failed = 0
    if not args.no_calibration:
        n = round(100.0 / args.calibration_step)
        dists = [50.0 + i * args.calibration_step for i in range(n + 1)]
        cal = _CsvSink(out / "calibration.csv")
        failed += _pool_map(
            _calibration_job, [(d, args.calibration_s, _radio(args)) for d in dists], args.workers,
            "calibration", cal.add,
        )  # fmt: skip
        rows = sorted(cal.rows, key=lambda r: r["distance_m"])
        _write_csv(out / "calibration.csv", rows)
        plot_calibration(rows, out / "calibration.png")
    runs = _CsvSink(out / "runs.csv")
    hist: dict[tuple, dict[float, int]] = {}

    def take(res: dict[str, Any]) -> None:
        r = res["row"]
        runs.add(r)
        h = hist.setdefault(tuple(r[k] for k in _HIST_KEYS), {})
        for b, c in res["histogram"].items():
            h[b * BIN_M] = h.get(b * BIN_M, 0) + c

    failed += _pool_map(run_job, _jobs(args), args.workers, "network", take)
    _report(out, runs.rows, hist)
    if failed:
        print(f"tpmp: error: {failed} simulation(s) failed", file=sys.stderr)
        return 1
    return 0


_HIST_KEYS = ("size", "motion", "protocol", "model", "rate_kbps")
"""Columns that identify one next-hop distance histogram in ``distances.csv``."""

_NUMERIC = {"size": int, "seed": int, "rate_kbps": float, "duration_s": float}
"""Columns of ``runs.csv`` that are not floats or strings."""


def _read_runs(dirs: Sequence[Path]) -> tuple[list[dict[str, Any]], dict[tuple, dict[float, int]]]:
    """Rows of ``runs.csv`` and the histograms of ``distances.csv`` from earlier ``--out`` dirs."""
    rows: list[dict[str, Any]] = []
    hist: dict[tuple, dict[float, int]] = {}
    for d in dirs:
        with (d / "runs.csv").open() as fh:
            for r in csv.DictReader(fh):
                rows.append({k: _parse(k, v) for k, v in r.items()})
        with (d / "distances.csv").open() as fh:
            for r in csv.DictReader(fh):
                key = tuple(_parse(k, r[k]) for k in _HIST_KEYS)
                h = hist.setdefault(key, {})
                b = float(r["bin_lo_m"])
                h[b] = h.get(b, 0) + int(r["count"])
    return rows, hist


def _parse(key: str, value: str) -> Any:
    if key in _NUMERIC:
        return _NUMERIC[key](value)
    try:
        return float(value)
    except ValueError:
        return value


def _report(out: Path, rows: list[dict[str, Any]], hist: dict[tuple, dict[float, int]]) -> None:
    """Summaries (per size, over all sizes, the sweep), the histogram CSV and the plots."""
    from experiments.network.analysis import compare, summarize
    from experiments.network.plots import method_label, plot_distances, plot_network, plot_sweep

    main = [r for r in rows if r["model"] == DEFAULT_MODEL and r["rate_kbps"] == DEFAULT_RATE]
    keys = ["size", "motion", "protocol"]
    summary = sorted(summarize(main, keys), key=lambda r: tuple(r[k] for k in keys))
    _write_csv(out / "summary.csv", summary)
    overall = sorted(summarize(main, keys[1:]), key=lambda r: (r["motion"], r["protocol"]))
    _write_csv(out / "overall.csv", overall)
    by_protocol = summarize(main, ["protocol"])
    _write_csv(out / "by_protocol.csv", by_protocol)
    _write_csv(out / "comparison.csv", compare(summary, overall, by_protocol))
    _write_csv(
        out / "distances.csv",
        (
            {**dict(zip(_HIST_KEYS, k, strict=True)), "bin_lo_m": b, "count": c}
            for k, h in sorted(hist.items())
            for b, c in sorted(h.items())
        ),
    )
    if main:
        plot_network(summary, out / "network.png")
        plot_distances(
            {k: h for k, h in hist.items() if k[3] == DEFAULT_MODEL and k[4] == DEFAULT_RATE},
            out / "distances.png",
        )
    sweep = [r for r in rows if r["model"] != DEFAULT_MODEL]
    if sweep:
        sk = ["model", "rate_kbps", "protocol"]
        sweep_summary = sorted(summarize(sweep, sk), key=lambda r: tuple(r[k] for k in sk))
        _write_csv(out / "sweep.csv", sweep_summary)
        plot_sweep(sweep_summary, out / "sweep.png")
    for r in [*summary, *({**r, "size": "all"} for r in overall)]:
        label = method_label(r["motion"], r["protocol"])
        print(
            f"K={r['size']:<4} {label:<22} runs {r['runs']:<3} loss {100 * r['loss']:6.2f} %"
            f"  delay {r['delay_ms']:8.2f} ms  next hop {r['mean_next_hop_m']:6.1f} m"
            f"  >80 m {100 * r['beyond_80m']:5.1f} %  cyclic {100 * r['cyclic']:5.2f} %"
            f"  missing {100 * r['missing']:5.2f} %"
        )
    print(f"wrote {out}/")

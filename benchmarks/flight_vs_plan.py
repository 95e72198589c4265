"""The plan and the flight side by side (issue 15): ``python -m benchmarks.flight_vs_plan``.

For each seed, the demo's scenario (``tpmp demo``: 10 UAVs, 20 targets, a
500 m area, 3 s mean gap, 12 m/s, 2 m/s², planning margin 5 m) runs through
``tpmp plan``'s online simulator with blended transitions and through the
flying swarm on the mock (:func:`gcs.demo.run`: real agent processes, Zenoh,
MAVLink, the agent's default transitions: ``[swarm] blend = true``) at the
same speed and acceleration. Printed per seed: mean coverage time (from submission to the
phase-end ``covered``; and to the first ``in_view`` where the recording has
it), average coverage, braked and blended transitions, the longest Ẽ edge
(the plan's trajectories; the flight's ground truth) and violations, and the
flight's covered targets and safety alarms; then the flight over the plan; then
the same over all seeds (means; the longest edge is the longest). The issue
asks three seeds (the default). The flight takes a few minutes of wall time
per seed.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from experiments.online import simulate
from experiments.scenario import generate

V_MAX = 12.0
A_MAX = 2.0
MARGIN_M = 5.0


def plan_row(seed: int, uavs: int, targets: int) -> dict[str, float]:
    """``tpmp plan``'s figures for the demo's scenario of ``seed`` (blended transitions)."""
    sc = generate(uavs, targets, seed, size_m=500.0, mean_interval_s=3.0, v_max=V_MAX)
    res = simulate(sc, transition_mode="blend", a_max=A_MAX, margin=MARGIN_M)
    m, tr = res.metrics, res.trajectories
    longest = max(
        math.dist(pa[1:], pb[1:])
        for a, b in sc.topology.edges
        for pa, pb in zip(tr[a], tr[b], strict=True)
    )
    return {
        "view_s": m.get("mean_in_view_time", math.nan),
        "cover_s": m["mean_coverage_time"],
        "avg_cov": m["average_coverage"],
        "braked": m.get("braked_transitions", 0.0),
        "blended": m.get("blended_transitions", 0.0),
        "longest_m": longest,
        "violations": float(longest > sc.r_c),
    }


def flight_row(seed: int, uavs: int, targets: int, out: Path) -> dict[str, float]:
    """The flying swarm's figures for the same scenario (``tpmp demo`` on the mock)."""
    from gcs.demo import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)  # the demo's own options and defaults (blending on, hosting by the cores)
    argv = ["--uavs", str(uavs), "--targets", str(targets), "--seed", str(seed)]
    argv += ["--out", str(out), "--size", "500", "--interval", "3", "--v-max", str(V_MAX)]
    args = p.parse_args([*argv, "--flavour", "px4", "--timeout", "900"])
    status = run(args)
    r = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return {
        "view_s": r.get("mean_in_view_time_s", math.nan),
        "cover_s": r.get("mean_coverage_time_s", math.nan),
        "avg_cov": r.get("average_coverage", math.nan),
        "braked": r.get("braked_transitions", math.nan),
        "blended": r.get("blended_transitions", math.nan),
        "longest_m": r.get("longest_edge_m", math.nan),
        "violations": r.get("violations", math.nan),
        "covered": r.get("covered", math.nan),
        "alarms": r.get("alarms", math.nan),
        "status": float(status),
    }


def main(seeds: list[int], *, uavs: int = 10, targets: int = 20, out: Path | None = None) -> int:
    """Print the plan's and the flight's figures per seed, then the flight over the plan."""
    head = (
        f"{'seed':>4} {'run':>6} {'cover s':>8} {'view s':>7} {'avg cov':>7} {'braked':>6} "
        f"{'blended':>7} {'longest m':>9} {'viol':>4}"
    )
    print(head, flush=True)
    base = out or Path(tempfile.mkdtemp(prefix="flight_vs_plan_"))
    rows: dict[str, list[dict[str, float]]] = {"plan": [], "flight": []}
    for seed in seeds:
        plan = plan_row(seed, uavs, targets)
        flight = flight_row(seed, uavs, targets, base / f"seed{seed}")
        rows["plan"].append(plan)
        rows["flight"].append(flight)
        tail = f"covered {flight['covered']:.0f}/{targets}, alarms {flight['alarms']:.0f}"
        _print(f"{seed}", plan, flight, tail)
    mean = {
        name: {k: (max if k == "longest_m" else _mean)([r[k] for r in rs]) for k in rs[0] if rs}
        for name, rs in rows.items()
        if rs
    }
    if mean:
        covered = sum(r["covered"] for r in rows["flight"])
        alarms = sum(r["alarms"] for r in rows["flight"])
        tail = f"covered {covered:.0f}/{targets * len(seeds)}, alarms {alarms:.0f}"
        _print("all", mean["plan"], mean["flight"], tail)
    return 0


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs)


def _print(seed: str, plan: dict[str, float], flight: dict[str, float], tail: str) -> None:
    """One seed's (or the mean's) rows: the plan, the flight, and the flight over the plan."""
    for name, row in (("plan", plan), ("flight", flight)):
        print(
            f"{seed:>4} {name:>6} {row['cover_s']:>8.2f} {row['view_s']:>7.2f} "
            f"{row['avg_cov']:>7.2f} {row['braked']:>6.0f} {row['blended']:>7.0f} "
            f"{row['longest_m']:>9.2f} {row['violations']:>4.0f}",
            flush=True,
        )
    print(
        f"{seed:>4} {'ratio':>6} {flight['cover_s'] / plan['cover_s']:>8.2f} "
        f"{flight['view_s'] / plan['view_s']:>7.2f} "
        f"{flight['avg_cov'] / plan['avg_cov']:>7.2%}  (flight / plan; goal <= 1.3, >= 97 %)"
        f"  {tail}",
        flush=True,
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--out", type=Path, help="folder for the flights' recordings (default: temp)")
    args = p.parse_args()
    raise SystemExit(main(args.seeds, out=args.out))

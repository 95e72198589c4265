"""``tpmp scenario``: write a random scenario like the paper's §7.1."""

from __future__ import annotations

import argparse

from experiments._io import fail, write_json
from experiments.scenario import ScenarioError, generate


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp scenario``."""
    p.add_argument("--uavs", type=int, required=True, help="number of UAVs K")
    p.add_argument("--targets", type=int, required=True, help="number of targets")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="scenario JSON to write")
    p.add_argument("--size", type=float, default=1000.0, help="side of the square area, m")
    p.add_argument("--r-s", type=float, default=50.0, help="sensing range, m")
    p.add_argument("--r-c", type=float, default=70.0, help="communication range, m")
    p.add_argument("--v-max", type=float, default=20.0, help="maximum speed, m/s")
    p.add_argument("--max-degree", type=int, default=3)
    p.add_argument("--interval", type=float, default=5.0, help="mean gap between targets, s")


def run(args: argparse.Namespace) -> int:
    """Generate and write the scenario."""
    try:
        s = generate(
            args.uavs,
            args.targets,
            args.seed,
            size_m=args.size,
            r_s=args.r_s,
            r_c=args.r_c,
            v_max=args.v_max,
            max_degree=args.max_degree,
            mean_interval_s=args.interval,
        )
    except ScenarioError as e:
        return fail(str(e))
    write_json(args.out, s.to_dict())
    print(f"wrote {args.out}: {len(s.uavs)} UAVs, {len(s.targets)} targets, seed {args.seed}")
    return 0

"""Planner benchmark: ``python benchmarks/plan_bench.py`` (same as ``tpmp bench plan``)."""

from tpmp.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", "plan"]))

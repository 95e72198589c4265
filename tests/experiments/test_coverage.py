"""CI-tiny runs of ``tpmp experiment coverage`` and ``recovery``: CSVs and figures are written."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from experiments import coverage, recovery

pytestmark = pytest.mark.live


def parse(module: object, argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    module.add_arguments(p)  # type: ignore[attr-defined]
    return p.parse_args(argv)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_coverage_tiny_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "coverage"
    argv = [
        "--sizes",
        "8",
        "--areas",
        "1",
        "--targets",
        "10",
        "--workers",
        "2",
        "--mip-time-limit",
        "3",
    ]
    args = parse(coverage, [*argv, "--out", str(out)])
    assert coverage.run(args) == 0
    runs = rows(out / "runs.csv")
    assert {r["algorithm"] for r in runs} == set(coverage.ALGORITHMS)
    for r in runs:
        assert 0 <= float(r["final_coverage"]) <= 10
        if r["algorithm"] in coverage.ONLINE:
            assert float(r["average_coverage"]) <= float(r["final_coverage"])
            assert float(r["coverage_time_s"]) >= 0
    mc = next(r for r in runs if r["algorithm"] == "MC-fixed")
    assert mc["mip_gap"] != "" and mc["mip_optimal"] in ("True", "False")
    per_round = rows(out / "rounds.csv")
    assert len(per_round) == 10 * len(coverage.ONLINE)
    assert {r["metric"] for r in rows(out / "comparison.csv")} == set(coverage.PAPER)
    for name in ("fig11_average_coverage", "fig12_online_coverage", "fig13_coverage_time",
                 "fig14_final_coverage"):  # fmt: skip
        assert (out / f"{name}.png").stat().st_size > 5_000
    assert "AC TPMP-fixed vs RAND-fixed" in capsys.readouterr().out


def test_coverage_same_scenario_for_every_algorithm() -> None:
    jobs = [coverage.Job(6, 0, alg, 6, 3, 2.0, 10, "shrink") for alg in ("TPMP-fixed", "STBA")]
    a, b = (coverage.run_job(j)[1] for j in jobs)
    assert [r["round"] for r in a] == [r["round"] for r in b] == list(range(1, 7))


def test_recovery_tiny_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "recovery"
    args = parse(
        recovery, [*["--sizes", "12", "20", "--areas", "2", "--workers", "1"], "--out", str(out)]
    )
    assert recovery.run(args) == 0
    runs = rows(out / "runs.csv")
    assert len(runs) == 2 * 2 * len(recovery.METHODS)
    for r in runs:
        assert float(r["distance_m"]) >= 0 and float(r["delay_s"]) >= 0
        assert int(r["degree"]) >= 2  # inner UAVs fail by default
    assert len(rows(out / "summary.csv")) == 2 * len(recovery.METHODS)
    assert (out / "fig19_recovery.png").stat().st_size > 5_000

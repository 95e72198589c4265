"""`tpmp gcs` refuses targets that name no place before it sends anything (issue 12, row 1)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs import cli

pytestmark = pytest.mark.live

DEMO = "config/demo.toml"  # no swarm runs: the refusal must come before connecting


def tpmp_gcs(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", "gcs", "--swarm", DEMO, *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--lat", "1e308", "--lon", "0"], "--lat 1e+308 is not a latitude (-90..90 degrees)"),
        (["--lat", "-90.5", "--lon", "0"], "--lat -90.5 is not a latitude"),
        (["--lat", "47", "--lon", "180.01"], "--lon 180.01 is not a longitude (-180..180 degrees)"),
        (["--lat", "nan", "--lon", "8"], "coordinates must be finite numbers"),
        (["1", "inf"], "coordinates must be finite numbers"),
        (["1", "2", "--id", "-3"], "--id -3 is not a target id"),
        (["1", "2", "--lat", "47", "--lon", "8"], "give either X Y or --lat/--lon"),
    ],
)
def test_gcs_target_refuses_before_connecting(args: list[str], message: str) -> None:
    r = tpmp_gcs("target", *args, "--no-wait")
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"tpmp gcs: error: {message}" in r.stderr
    assert "no agent of swarm" not in r.stderr  # it never tried to reach the swarm


def test_gcs_targets_refuses_a_scenario_with_infinite_coordinates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "sc.json"
    sc.write_text(json.dumps({"targets": [{"id": 1, "x": 1.0, "y": 2.0}]})[:-2] + ',{"id": 2, '
                  '"x": Infinity, "y": 0}]}')  # fmt: skip
    args = argparse.Namespace(scenario=str(sc), timeout=1.0)
    assert cli._targets(None, args) == 2  # type: ignore[arg-type]  # refused before any submission
    assert "targets [2] have non-finite times or coordinates" in capsys.readouterr().err

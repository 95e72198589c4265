"""``tpmp scenario`` and ``tpmp plan`` as processes: outputs, and clear errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.live

GOOD = {
    "r_s": 50.0,
    "r_c": 70.0,
    "v_max": 20.0,
    "uavs": [{"id": 0, "x": 0.0, "y": 0.0}, {"id": 1, "x": 60.0, "y": 0.0}],
    "edges": [[0, 1]],
    "targets": [
        {"id": 0, "x": 300.0, "y": 120.0, "t": 0.0},
        {"id": 1, "x": -50.0, "y": 400.0, "t": 3.5},
    ],
    "obstacles": [{"x": 150.0, "y": 50.0, "r": 20.0}],
}


def tpmp(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", *args], capture_output=True, text=True, timeout=120
    )


def test_scenario_then_plan(tmp_path: Path) -> None:
    sc = tmp_path / "s.json"
    out = tmp_path / "r.json"
    r = tpmp("scenario", "--uavs", "12", "--targets", "8", "--seed", "2", "--out", str(sc))
    assert r.returncode == 0, r.stderr
    data = json.loads(sc.read_text())
    assert len(data["uavs"]) == 12 and len(data["targets"]) == 8
    r = tpmp("plan", str(sc), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "average coverage" in r.stdout
    res = json.loads(out.read_text())
    assert set(res) >= {"trajectories", "targets", "phases", "metrics"}
    assert set(res["trajectories"]) == {str(i) for i in range(12)}
    assert {"average_coverage", "mean_coverage_time", "final_coverage"} <= set(res["metrics"])
    assert all({"appeared", "phase_end", "covered_by"} <= set(t) for t in res["targets"])
    assert [p["target"] for p in res["phases"]] == [t["id"] for t in res["targets"]]


def test_plan_the_documented_example(tmp_path: Path) -> None:
    sc = tmp_path / "s.json"
    sc.write_text(json.dumps(GOOD))
    r = tpmp("plan", str(sc), "--out", str(tmp_path / "r.json"), "--algorithm", "rand")
    assert r.returncode == 0, r.stderr
    r = tpmp("plan", str(sc), "--out", str(tmp_path / "r.json"), "--no-parallel")
    assert r.returncode == 0, r.stderr


def _broken(**changes: object) -> dict:
    d = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        keys = path.split("__")
        node = d
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        if value is KeyError:
            del node[last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return d


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (_broken(r_c=KeyError), "missing field 'r_c'"),
        (_broken(uavs__0__x=KeyError), "uavs[0]: missing field 'x'"),
        (_broken(targets__1__y=float("nan")), "targets[1]: field 'y' is not finite"),
        (_broken(edges=[[0, 1], [1, 0]]), "bad topology"),
        (_broken(edges=[]), "disconnected"),
        (_broken(edges=[[0, 7]]), "unknown UAV 7"),
        (_broken(uavs__1__x=100.0), "initial positions break the topology"),
        (_broken(v_max=-1.0), "v_max must be positive"),
        (_broken(uavs__0__id="a"), "uavs[0]: 'id' must be an integer"),
        ([1, 2], "top level must be a JSON object"),
    ],
)
def test_bad_scenarios_give_one_line_errors(tmp_path: Path, data: object, message: str) -> None:
    sc = tmp_path / "bad.json"
    # json.dumps writes NaN as a bare NaN literal, which Python's json reads back
    sc.write_text(json.dumps(data))
    r = tpmp("plan", str(sc), "--out", str(tmp_path / "r.json"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert message in lines[0]
    assert not (tmp_path / "r.json").exists()


def test_unreadable_and_invalid_json(tmp_path: Path) -> None:
    r = tpmp("plan", str(tmp_path / "missing.json"), "--out", str(tmp_path / "r.json"))
    assert r.returncode == 2 and "cannot read" in r.stderr
    (tmp_path / "x.json").write_text("{not json")
    r = tpmp("plan", str(tmp_path / "x.json"), "--out", str(tmp_path / "r.json"))
    assert r.returncode == 2 and "not valid JSON" in r.stderr

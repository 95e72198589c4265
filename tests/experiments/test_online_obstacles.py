"""``tpmp plan``'s simulator with obstacles: no trajectory segment inside a circle, any mode."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.online import simulate
from experiments.scenario import Scenario, ScenarioError, generate

from .test_online_blend import check_profiled

pytestmark = pytest.mark.live


def check_clear(sc: Scenario, traj: dict) -> None:
    """Every segment of every UAV's trajectory keeps out of every circle (dense check)."""
    s = np.linspace(0.0, 1.0, 201)[:, None]
    for u, tr in traj.items():
        arr = np.array(tr)[:, 1:]
        for a, b in itertools.pairwise(arr):
            pts = a + s * (b - a)
            for o in sc.obstacles:
                d = np.hypot(pts[:, 0] - o.x, pts[:, 1] - o.y).min()
                assert d >= o.r - 1e-3, f"UAV {u} flies {o.r - d:.3f} m into ({o.x}, {o.y})"


def across(obstacles: list[dict], targets: list[dict], fence: list | None = None) -> Scenario:
    d = {
        "r_s": 50.0,
        "r_c": 70.0,
        "v_max": 12.0,
        "uavs": [{"id": i, "x": 40.0 * i, "y": 0.0} for i in range(3)],
        "edges": [[0, 1], [1, 2]],
        "targets": targets,
        "obstacles": obstacles,
    }
    if fence is not None:
        d["fence"] = fence
    return Scenario.from_dict(d)


@pytest.mark.parametrize("mode", ["instant", "brake", "blend"])
def test_a_circle_between_swarm_and_target_is_flown_around(mode: str) -> None:
    sc = across([{"x": 40.0, "y": 200.0, "r": 40.0}], [{"id": 0, "x": 40.0, "y": 420.0, "t": 0.0}])
    res = simulate(sc, transition_mode=mode, margin=5.0)
    assert res.metrics["covered"] == 1
    check_clear(sc, res.trajectories)
    if mode != "instant":
        check_profiled(sc, res, 5.0)
    assert res.metrics["motion_plans"] >= 3  # a route of several legs, not one straight leg


@pytest.mark.parametrize("mode", ["brake", "blend"])
def test_midway_targets_among_obstacles(mode: str) -> None:
    sc = across(
        [{"x": 40.0, "y": 200.0, "r": 40.0}, {"x": 200.0, "y": 330.0, "r": 30.0}],
        [
            {"id": 0, "x": 40.0, "y": 420.0, "t": 0.0},
            {"id": 1, "x": 110.0, "y": 430.0, "t": 8.0},
            {"id": 2, "x": 0.0, "y": 450.0, "t": 14.0},
        ],
    )
    res = simulate(sc, transition_mode=mode, margin=5.0)
    assert res.metrics["covered"] == 3
    assert res.metrics[f"{'blend' if mode == 'blend' else 'brak'}ed_transitions"] >= 1
    check_clear(sc, res.trajectories)
    check_profiled(sc, res, 5.0)


def test_a_target_behind_a_closed_wall_is_given_up_with_the_reason() -> None:
    wall = [
        {
            "x": 40.0 + 140 * math.cos(k * math.pi / 11),
            "y": 400.0 + 140 * math.sin(k * math.pi / 11),
            "r": 25.0,
        }
        for k in range(22)
    ]
    sc = across(wall, [{"id": 0, "x": 40.0, "y": 400.0, "t": 0.0}])
    res = simulate(sc, transition_mode="blend", margin=5.0)
    (t,) = res.targets
    assert t["reason"] is not None and "no clear route" in t["reason"]
    assert res.metrics["given_up"] == 1
    check_clear(sc, res.trajectories)


def test_the_fence_holds_in_the_simulator() -> None:
    fence = [[-60.0, -60.0], [300.0, -60.0], [300.0, 600.0], [-60.0, 600.0]]
    sc = across(
        [{"x": 40.0, "y": 200.0, "r": 40.0}], [{"id": 0, "x": 40.0, "y": 420.0, "t": 0.0}], fence
    )
    res = simulate(sc, transition_mode="blend", margin=5.0)
    assert res.metrics["covered"] == 1
    for tr in res.trajectories.values():
        for _, x, y in tr:
            assert -60.0 <= x <= 300.0 and -60.0 <= y <= 600.0
    assert Scenario.from_dict(sc.to_dict()) == sc
    with pytest.raises(ScenarioError, match="outside the fence"):
        across([], [], [[100.0, 100.0], [200.0, 100.0], [200.0, 200.0]])
    with pytest.raises(ScenarioError, match="fence"):
        across([], [], [[0.0, 0.0], [1.0, "x"], [2.0, 2.0]])


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["brake", "blend"]))
def test_random_scenarios_with_circles_stay_clear(seed: int, mode: str) -> None:
    base = generate(5, 5, seed, size_m=400.0, mean_interval_s=3.0, v_max=12.0)
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(4):
        x, y = rng.uniform(-200, 200, 2)
        r = float(rng.uniform(10, 30))
        if all(math.hypot(u.x - x, u.y - y) > r + 1 for u in base.uavs):
            obstacles.append({"x": float(x), "y": float(y), "r": r})
    d = base.to_dict()
    d["obstacles"] = obstacles
    sc = Scenario.from_dict(d)
    res = simulate(sc, transition_mode=mode, margin=5.0)
    assert res.metrics["covered"] + res.metrics["given_up"] == 5
    check_clear(sc, res.trajectories)
    check_profiled(sc, res, 5.0)


def test_tpmp_plan_routes_around_the_obstacle_as_a_process(tmp_path: Path) -> None:
    sc = across([{"x": 40.0, "y": 200.0, "r": 40.0}], [{"id": 0, "x": 40.0, "y": 420.0, "t": 0.0}])
    path = tmp_path / "sc.json"
    path.write_text(json.dumps(sc.to_dict()))
    out = tmp_path / "r.json"
    r = subprocess.run(
        [sys.executable, "-m", "tpmp", "plan", str(path), "--out", str(out), "--margin", "5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["metrics"]["covered"] == 1
    check_clear(sc, {int(u): tr for u, tr in res["trajectories"].items()})

"""The online simulator on the agent's profile: brake vs blend, in-view times, the CLI."""

from __future__ import annotations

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
from experiments.scenario import Scenario, generate

pytestmark = pytest.mark.live

MARGIN = 5.0


def check_profiled(sc: Scenario, res: object, margin: float) -> None:
    """Shared breakpoints; no faster than v_max between them; Ẽ within r_c - margin at each.

    (Or within the longest initial edge, if longer: TP3 shortens only the edges it moves.)
    """
    traj = res.trajectories  # type: ignore[attr-defined]
    topo = sc.topology
    times = [p[0] for p in traj[topo.ids[0]]]
    assert times == sorted(times)
    for tr in traj.values():
        assert [p[0] for p in tr] == times, "breakpoints differ between UAVs"
    arr = {u: np.array(tr) for u, tr in traj.items()}
    start = sc.positions
    bound = max([sc.r_c - margin] + [math.dist(start[a], start[b]) for a, b in topo.edges])
    for a, b in topo.edges:
        d = np.hypot(*(arr[a][:, 1:] - arr[b][:, 1:]).T)
        assert d.max() <= bound + 1e-6, f"edge ({a}, {b}) reaches {d.max():.3f} m"
    dt = np.diff(times)
    for tr in arr.values():
        step = np.hypot(*np.diff(tr[:, 1:], axis=0).T)
        assert np.all(step <= sc.v_max * dt * (1 + 1e-3) + 1e-9)


@settings(max_examples=6, deadline=None)
@given(
    k=st.integers(2, 8),
    m=st.integers(1, 8),
    seed=st.integers(0, 10_000),
    mode=st.sampled_from(["brake", "blend"]),
)
def test_profiled_runs_keep_the_topology(k: int, m: int, seed: int, mode: str) -> None:
    sc = generate(k, m, seed, size_m=400.0, mean_interval_s=3.0, v_max=12.0)
    res = simulate(sc, transition_mode=mode, margin=MARGIN)
    check_profiled(sc, res, MARGIN)
    assert res.metrics["covered"] + res.metrics["given_up"] == m
    if mode == "brake":
        assert res.metrics["blended_transitions"] == 0
    for t in res.targets:
        if t["reason"] is None:
            assert t["appeared"] <= t["in_view"] <= t["phase_end"] + 1e-9
            tr = np.array(res.trajectories[t["covered_by"]])
            at = tr[np.searchsorted(tr[:, 0], t["phase_end"])]
            assert math.dist(at[1:], (t["x"], t["y"])) <= sc.r_s + 1e-6


def test_blend_brakes_less_and_covers_sooner_than_brake() -> None:
    sc = generate(6, 8, 3, size_m=400.0, mean_interval_s=3.0, v_max=12.0)
    brake = simulate(sc, transition_mode="brake", margin=MARGIN)
    blend = simulate(sc, transition_mode="blend", margin=MARGIN)
    for res in (brake, blend):
        check_profiled(sc, res, MARGIN)
        assert res.metrics["covered"] == 8
    assert brake.metrics["braked_transitions"] == 3
    assert blend.metrics["braked_transitions"] < brake.metrics["braked_transitions"]
    assert blend.metrics["blended_transitions"] >= 1
    assert blend.metrics["mean_coverage_time"] < brake.metrics["mean_coverage_time"] - 2.0
    assert blend.metrics["mean_in_view_time"] < brake.metrics["mean_in_view_time"]


def _two_uavs(targets: list[dict]) -> Scenario:
    return Scenario.from_dict(
        {
            "r_s": 50.0,
            "r_c": 70.0,
            "v_max": 12.0,
            "uavs": [{"id": 0, "x": 0.0, "y": 0.0}, {"id": 1, "x": 60.0, "y": 0.0}],
            "edges": [[0, 1]],
            "targets": targets,
        }
    )


@pytest.mark.parametrize("mode", ["instant", "brake", "blend"])
def test_in_view_is_the_first_instant_within_r_s(mode: str) -> None:
    # target 0 far east; target 1 appears beside UAV 0 just after the swarm leaves
    sc = _two_uavs(
        [{"id": 0, "x": 400.0, "y": 0.0, "t": 0.0}, {"id": 1, "x": 30.0, "y": 30.0, "t": 1.0}]
    )
    res = simulate(sc, transition_mode=mode)
    t0, t1 = res.targets
    # the root stops exactly r_s short of target 0: in view when its phase ends
    assert t0["in_view_by"] == 1 and t0["in_view"] == pytest.approx(t0["phase_end"])
    assert t1["in_view"] == pytest.approx(1.0)  # within r_s the moment it appears
    assert t1["phase_end"] > 5.0
    assert res.metrics["mean_in_view_time"] < res.metrics["mean_coverage_time"] - 2.0


def test_in_view_on_a_straight_flight_matches_the_geometry() -> None:
    sc = _two_uavs([{"id": 0, "x": 400.0, "y": 0.0, "t": 0.0}])
    res = simulate(sc, transition_mode="instant")
    t = res.targets[0]
    # both UAVs fly the same 290 m east at 12 m/s; UAV 1 starts at x = 60 and sees x = 350
    assert t["in_view_by"] == 1
    assert t["in_view"] == pytest.approx(290.0 / 12.0, abs=1e-6)


def test_bad_transition_is_refused() -> None:
    sc = _two_uavs([])
    with pytest.raises(ValueError, match="unknown transition"):
        simulate(sc, transition_mode="teleport")
    with pytest.raises(ValueError, match="a_max"):
        simulate(sc, transition_mode="blend", a_max=float("nan"))


def test_plan_cli_transitions(tmp_path: Path) -> None:
    sc = generate(4, 4, 2, size_m=300.0, mean_interval_s=2.0, v_max=12.0)
    path = tmp_path / "sc.json"
    path.write_text(json.dumps(sc.to_dict()))
    out = {}
    for mode in ("brake", "blend"):
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "tpmp",
                "plan",
                str(path),
                "--out",
                str(tmp_path / f"{mode}.json"),
                "--transition",
                mode,
                "--a-max",
                "2",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        assert f"{mode}: mean time to in view" in r.stdout
        out[mode] = json.loads((tmp_path / f"{mode}.json").read_text())
        assert "braked_transitions" in out[mode]["metrics"]
        assert all("in_view" in t for t in out[mode]["targets"])
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tpmp",
            "plan",
            str(path),
            "--out",
            str(tmp_path / "x.json"),
            "--a-max",
            "-1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--a-max" in r.stderr


def test_a_fold_deferred_by_a_blend_is_tried_again() -> None:
    # a target arrives while a blend is running and cannot be blended into it (seed 3: with
    # the halt cap of issue 15, seed 5's blends no longer defer a fold)
    sc = generate(10, 20, 3, size_m=500.0, mean_interval_s=2.0, v_max=12.0)
    res = simulate(sc, transition_mode="blend", margin=MARGIN)
    assert res.metrics["deferred_folds"] >= 1
    assert res.metrics["covered"] == 20
    check_profiled(sc, res, MARGIN)

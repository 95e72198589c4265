"""The online simulator: every phase keeps Ẽ at every breakpoint, speeds stay under v_max."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.online import simulate
from experiments.scenario import Scenario, generate
from planner import Topology


def check_trajectories(scenario: Scenario, traj: dict[int, list[list[float]]]) -> None:
    """All UAVs share breakpoints; Ẽ holds at each; speeds within v_max between them."""
    topo = scenario.topology
    times = [p[0] for p in traj[topo.ids[0]]]
    for tr in traj.values():
        assert [p[0] for p in tr] == times, "breakpoints differ between UAVs"
        assert times == sorted(times)
    for k, t in enumerate(times):
        at = {u: (tr[k][1], tr[k][2]) for u, tr in traj.items()}
        assert not topo.violations(at, scenario.r_c), f"edge broken at t={t}"
        if k:
            dt = t - times[k - 1]
            for tr in traj.values():
                d = math.dist(tr[k][1:], tr[k - 1][1:])
                assert d <= scenario.v_max * dt * (1 + 1e-9) + 1e-9


@settings(max_examples=12, deadline=None)
@given(
    k=st.integers(2, 40),
    m=st.integers(1, 25),
    seed=st.integers(0, 10_000),
    algorithm=st.sampled_from(["tpmp", "rand"]),
    parallel=st.booleans(),
)
def test_online_runs_keep_the_topology(
    k: int, m: int, seed: int, algorithm: str, parallel: bool
) -> None:
    scenario = generate(k, m, seed, mean_interval_s=3.0)
    res = simulate(scenario, algorithm=algorithm, parallel=parallel, seed=seed)
    check_trajectories(scenario, res.trajectories)
    for plan in res.plans:
        assert not scenario.topology.violations(plan.dest, scenario.r_c)
    assert len(res.phases) == m
    assert res.metrics["covered"] + res.metrics["given_up"] == m
    for t, ph in zip(res.targets, res.phases, strict=True):
        assert ph["n_i"] <= [x["id"] for x in res.targets].index(t["id"])
        if t["reason"] is None:
            assert t["covered_by"] is not None
            # covered at the end of its phase
            tr = res.trajectories[t["covered_by"]]
            at = next(p for p in tr if p[0] == t["phase_end"])
            assert math.dist(at[1:], (t["x"], t["y"])) <= scenario.r_s + 1e-6


def test_metrics_on_a_hand_made_scenario() -> None:
    # Two UAVs; target 0 at t=0 beside UAV 1, target 1 at t=100 far east.
    sc = Scenario.from_dict(
        {
            "r_s": 50.0,
            "r_c": 70.0,
            "v_max": 20.0,
            "uavs": [{"id": 0, "x": 0.0, "y": 0.0}, {"id": 1, "x": 60.0, "y": 0.0}],
            "edges": [[0, 1]],
            "targets": [
                {"id": 0, "x": 60.0, "y": 10.0, "t": 0.0},
                {"id": 1, "x": 300.0, "y": 0.0, "t": 100.0},
            ],
        }
    )
    res = simulate(sc)
    t0, t1 = res.targets
    assert t0["phase_end"] == 0.0 and t0["covered_by"] == 1  # already covered: no motion
    assert t1["covered_by"] is not None and t1["phase_end"] > 100.0
    # reaching x = 300 drags both UAVs east, out of sensing range of target 0
    assert res.phases[0]["n_i"] == 0 and res.phases[1]["n_i"] == 0
    assert res.metrics["average_coverage"] == 0.0
    assert res.metrics["final_coverage"] >= 1
    assert res.metrics["mean_coverage_time"] == pytest.approx((0 + t1["phase_end"] - 100) / 2)


def test_midway_target_is_folded_in() -> None:
    sc = Scenario.from_dict(
        {
            "r_s": 50.0,
            "r_c": 70.0,
            "v_max": 20.0,
            "uavs": [{"id": i, "x": 60.0 * i, "y": 0.0} for i in range(4)],
            "edges": [[0, 1], [1, 2], [2, 3]],
            "targets": [
                {"id": 0, "x": 180.0, "y": 300.0, "t": 0.0},
                {"id": 1, "x": 120.0, "y": 310.0, "t": 1.0},
            ],
        }
    )
    par = simulate(sc, parallel=True)
    seq = simulate(sc, parallel=False)
    assert par.targets[0]["phase_end"] == par.targets[1]["phase_end"]
    assert seq.targets[1]["phase_end"] > seq.targets[0]["phase_end"]
    assert par.metrics["mean_coverage_time"] < seq.metrics["mean_coverage_time"]
    check_trajectories(sc, par.trajectories)


def test_rand_uses_random_roots_reproducibly() -> None:
    sc = generate(20, 10, 3)
    a = simulate(sc, algorithm="rand", seed=5)
    b = simulate(sc, algorithm="rand", seed=5)
    assert [t["root"] for t in a.targets] == [t["root"] for t in b.targets]
    assert Topology([u.id for u in sc.uavs], sc.edges) == sc.topology

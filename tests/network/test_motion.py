"""What ns-3 is fed, checked without ns-3: waypoints, static tables over Ẽ, traffic."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from experiments.network.motion import (
    Flow,
    pair_count,
    position_at,
    trace_route,
    traffic,
    waypoints,
)
from experiments.online import _positions_at, simulate
from experiments.scenario import generate

DURATION_S = 100.0


@pytest.fixture(scope="module", params=["tpmp", "rand"])
def flown(request: pytest.FixtureRequest) -> tuple:
    scenario = generate(12, 20, seed=3)
    result = simulate(scenario, algorithm=request.param, seed=3)
    return scenario, result.trajectories


def test_waypoints_reproduce_the_plan_at_sampled_times(flown: tuple) -> None:
    _, traj = flown
    wps = {u: waypoints(tr, DURATION_S) for u, tr in traj.items()}
    for t in np.linspace(0.0, DURATION_S, 777):
        expected = _positions_at(traj, float(t))
        for u, w in wps.items():
            assert math.dist(position_at(w, float(t)), expected[u]) < 1e-6


def test_waypoints_start_at_zero_end_at_duration_and_increase(flown: tuple) -> None:
    _, traj = flown
    for tr in traj.values():
        w = waypoints(tr, DURATION_S)
        assert w[0][0] == 0.0 and w[-1][0] == DURATION_S
        assert all(b[0] > a[0] for a, b in itertools.pairwise(w))


def test_flown_motion_keeps_every_edge_within_r_c(flown: tuple) -> None:
    """The premise of static routing: every link of Ẽ stays within r_c for the whole flight."""
    scenario, traj = flown
    wps = {u: waypoints(tr, DURATION_S) for u, tr in traj.items()}
    times = sorted({p[0] for w in wps.values() for p in w} | set(np.linspace(0, DURATION_S, 501)))
    for t in times:
        pos = {u: position_at(w, t) for u, w in wps.items()}
        for a, b in scenario.topology.edges:
            assert math.dist(pos[a], pos[b]) <= scenario.r_c + 1e-6


def test_static_tables_give_loop_free_paths_along_the_tree() -> None:
    topo = generate(30, 0, seed=5).topology
    tables = topo.routing_tables()
    for s in topo.ids:
        for d in topo.ids:
            if s != d:
                status, path = trace_route(tables, s, d)
                assert status == "ok"
                assert path == topo.path(s, d)
                assert all(b in topo.neighbors(a) for a, b in itertools.pairwise(path))


def test_trace_route_names_loops_and_holes() -> None:
    assert trace_route({0: {3: 1}, 1: {3: 2}, 2: {3: 1}}, 0, 3) == ("cyclic", [0, 1, 2, 1])
    assert trace_route({0: {3: 1}, 1: {}}, 0, 3) == ("missing", [0, 1])
    assert trace_route({}, 0, 3) == ("missing", [0])


def test_pair_counts_are_the_papers() -> None:
    assert [pair_count(k) for k in (25, 50, 80, 100)] == [8, 16, 26, 33]
    assert pair_count(1) == 0 and pair_count(2) == 1


def test_traffic_redraws_distinct_pairs_every_epoch() -> None:
    ids = list(range(25))
    flows = traffic(ids, 8, DURATION_S, rng=np.random.default_rng(7))
    assert len(flows) == 8 * 20
    for k in range(20):
        epoch = [f for f in flows if f.start_s == 5.0 * k]
        assert len(epoch) == 8
        assert all(f.stop_s == 5.0 * (k + 1) for f in epoch)
        assert len({(f.src, f.dst) for f in epoch}) == 8
    assert flows == traffic(ids, 8, DURATION_S, rng=np.random.default_rng(7))
    assert flows != traffic(ids, 8, DURATION_S, rng=np.random.default_rng(8))


def test_traffic_last_epoch_is_cut_at_the_duration() -> None:
    flows = traffic([0, 1, 2], 1, 12.0, rng=np.random.default_rng(0))
    assert [(f.start_s, f.stop_s) for f in flows] == [(0.0, 5.0), (5.0, 10.0), (10.0, 12.0)]


def test_traffic_refuses_more_pairs_than_exist() -> None:
    with pytest.raises(ValueError, match="3 pairs"):
        traffic([0, 1], 3, 10.0, rng=np.random.default_rng(0))


@pytest.mark.parametrize(
    ("src", "dst", "start", "stop"), [(1, 1, 0, 5), (0, 1, 5, 5), (0, 1, -1, 2)]
)
def test_flow_refuses_self_and_empty_windows(src: int, dst: int, start: float, stop: float) -> None:
    with pytest.raises(ValueError):
        Flow(src, dst, start, stop)

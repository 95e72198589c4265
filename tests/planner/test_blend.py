"""Blending a running plan into a new one: Ẽ, speed and acceleration limits, continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import PlannerError, Topology, plan_target
from planner.blend import (
    A_HEADROOM,
    Blend,
    Course,
    Motion,
    blend_into,
    brake,
    breakpoints,
    course,
    motion_from_dict,
    motion_to_dict,
    sample,
    transition,
)
from planner.errors import InfeasibleError
from planner.ulmc import Profile

from .swarms import chained_plans, random_swarm

R_C, R_S, MARGIN, V, A = 70.0, 50.0, 5.0, 12.0, 2.0
A_LIM = A_HEADROOM * A


def dense_times(m: Motion, t_from: float, t_to: float, n: int = 800) -> np.ndarray:
    """Uniform samples plus both sides of every breakpoint in the window."""
    eps = 1e-7
    bps = [b + d for b in breakpoints(m) if t_from <= b <= t_to for d in (-eps, 0.0, eps)]
    ts = np.concatenate([np.linspace(t_from, t_to, n), np.array(bps)])
    return np.unique(np.clip(ts, t_from, t_to))


def check_motion(m: Motion, topo: Topology, t_from: float, t_to: float) -> None:
    """No Ẽ edge over r_c - margin, speed within v_max, acceleration within the limit."""
    ids, P, Vel, Acc = sample(m, dense_times(m, t_from, t_to))
    index = {u: k for k, u in enumerate(ids)}
    for a, b in topo.edges:
        d = np.hypot(*(P[index[a]] - P[index[b]]).T)
        assert d.max() <= R_C - MARGIN + 1e-6, f"edge ({a}, {b}) reaches {d.max():.3f} m"
    speed = np.hypot(Vel[..., 0], Vel[..., 1]).max()
    accel = np.hypot(Acc[..., 0], Acc[..., 1]).max()
    assert speed <= V * (1 + 1e-3), f"speed {speed:.4f} m/s"
    assert accel <= A_LIM * (1 + 1e-9), f"acceleration {accel:.4f} m/s²"


def check_joins(b: Blend) -> None:
    """Position and velocity continuous where the blend starts and where it ends."""
    dt = 1e-6
    t1 = b.t0 + b.duration_s
    for u in b.ids:
        for before, after, t in ((b.old, b, b.t0), (b, b.new, t1)):
            p0, v0 = before.setpoint(u, t - dt)
            p1, v1 = after.setpoint(u, t + dt)
            assert math.dist(p0, p1) <= 2 * V * dt + 1e-9
            assert math.dist(v0, v1) <= 2 * A_LIM * dt + 1e-9
        assert b.setpoint(u, b.t0) == b.old.setpoint(u, b.t0)


def plan(topo: Topology, pos: dict, tau: tuple[float, float]) -> dict:
    """TP3's destinations with the planning margin."""
    return dict(
        plan_target(topo, pos, tau, {}, r_c=R_C, r_s=R_S, margin=MARGIN).result.destinations
    )


@settings(max_examples=25, deadline=None)
@given(
    k=st.integers(2, 7),
    seed=st.integers(0, 10_000),
    frac=st.floats(0.02, 0.98),
    nested=st.floats(0.0, 1.0),
)
def test_blends_keep_the_topology_and_the_limits(
    k: int, seed: int, frac: float, nested: float
) -> None:
    chain = chained_plans(k, seed, r_c=R_C, r_s=R_S, margin=MARGIN)
    if chain is None:
        return  # TP3 gave up: nothing to fly
    topo, pos, (d1, d2, d3) = chain
    old = course(pos, d1, t_dep=0.0, v_max=V, a_max=A)
    t0 = frac * old.t_end
    b = blend_into(old, d2, t0, v_max=V, a_max=A)
    if b is None:  # the fallback: brake, then fly the new plan from rest
        stop = brake(old, t0)
        check_motion(stop, topo, 0.0, stop.t_end)
        return
    check_motion(b, topo, 0.0, b.t_end + 1.0)
    if isinstance(b, Blend):
        check_joins(b)
    end = b.positions(b.t_end)
    assert all(math.dist(end[u], d2[u]) < 1e-9 for u in d2)
    if not isinstance(b, Blend):
        return
    # a second target while the first blend is still running
    t2 = b.t0 + nested * b.duration_s
    b2 = blend_into(b, d3, t2, v_max=V, a_max=A)
    if b2 is not None:
        check_motion(b2, topo, 0.0, b2.t_end + 1.0)
        if isinstance(b2, Blend):
            check_joins(b2)


def test_straight_on_blends_quickly_and_arrives_earlier_than_braking() -> None:
    start = {0: (0.0, 0.0), 1: (0.0, 30.0)}
    old = course(start, {0: (300.0, 0.0), 1: (300.0, 30.0)}, t_dep=0.0, v_max=V, a_max=A)
    new_dest = {0: (350.0, 40.0), 1: (350.0, 70.0)}
    b = blend_into(old, new_dest, 15.0, v_max=V, a_max=A)
    assert isinstance(b, Blend) and b.duration_s < 15.0
    stop = brake(old, 15.0)
    after = course(stop.final, new_dest, t_dep=stop.t_end, v_max=V, a_max=A)
    assert b.t_end < after.t_end - 2.0
    # the swarm never slows below 80 % of its cruise speed: no stop between the plans
    _, _, Vel, _ = sample(b, np.linspace(15.0, b.t0 + b.duration_s, 200))
    assert np.hypot(Vel[..., 0], Vel[..., 1]).min() > 0.8 * V


def test_no_window_meets_the_limits_within_the_cap() -> None:
    old = course({0: (0.0, 0.0)}, {0: (300.0, 0.0)}, t_dep=0.0, v_max=V, a_max=A)
    assert blend_into(old, {0: (-300.0, 0.0)}, 15.0, v_max=V, a_max=A, max_duration_s=5.0) is None


def test_blend_at_rest_is_the_new_course() -> None:
    old = course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=V, a_max=A)
    t = old.t_end + 1.0
    new = blend_into(old, {0: (100.0, 50.0)}, t, v_max=V, a_max=A)
    assert new == course({0: (100.0, 0.0)}, {0: (100.0, 50.0)}, t_dep=t, v_max=V, a_max=A)


def test_round_trip_and_per_uav_description() -> None:
    old = course(
        {0: (0.0, 0.0), 1: (0.0, 30.0)},
        {0: (300.0, 0.0), 1: (300.0, 30.0)},
        t_dep=0.0,
        v_max=V,
        a_max=A,
    )
    b = blend_into(old, {0: (350.0, 40.0), 1: (350.0, 70.0)}, 15.0, v_max=V, a_max=A)
    assert isinstance(b, Blend)
    b2 = blend_into(b, {0: (360.0, 60.0), 1: (360.0, 90.0)}, 18.0, v_max=V, a_max=A)
    assert isinstance(b2, Blend) and isinstance(b2.old, Blend)
    again = motion_from_dict(motion_to_dict(b2))
    assert again == b2
    mine = motion_from_dict(motion_to_dict(b2.only([1])))
    for t in (10.0, 18.0, 20.0, 30.0, 60.0):
        assert mine.setpoint(1, t) == b2.setpoint(1, t)


@pytest.mark.parametrize(
    "bad",
    [
        {
            "kind": "course",
            "start": {"0": [0, 0]},
            "dest": {"1": [0, 0]},
            "profile": {"t_dep": 0, "length": 0, "v": 1, "a": 1},
        },
        {
            "kind": "course",
            "start": {"0": [0, "x"]},
            "dest": {"0": [0, 0]},
            "profile": {"t_dep": 0, "length": 0, "v": 1, "a": 1},
        },
        {
            "kind": "course",
            "start": {"0": [0, 0]},
            "dest": {"0": [0, 0]},
            "profile": {"t_dep": float("nan"), "length": 0, "v": 1, "a": 1},
        },
        {
            "kind": "course",
            "start": {"0": [0, 0]},
            "dest": {"0": [0, 0]},
            "profile": {"t_dep": 0, "length": 0, "v": -1, "a": 1},
        },
        {"kind": "blend", "old": {"kind": "teleport"}, "new": {}, "t0": 0, "duration_s": 1},
        {"kind": "blend", "t0": 0, "duration_s": 1},
    ],
)
def test_bad_descriptions_are_refused(bad: dict) -> None:
    with pytest.raises(InfeasibleError):
        motion_from_dict(bad)


def test_deep_nesting_is_refused() -> None:
    c = motion_to_dict(course({0: (0.0, 0.0)}, {0: (1.0, 0.0)}, t_dep=0.0, v_max=V, a_max=A))
    d = c
    for _ in range(12):
        d = {"kind": "blend", "old": d, "new": c, "t0": 0.0, "duration_s": 1.0}
    with pytest.raises(InfeasibleError, match="nested deeper"):
        motion_from_dict(d)


def test_blend_refuses_other_uavs() -> None:
    old: Course = course({0: (0.0, 0.0)}, {0: (1.0, 0.0)}, t_dep=0.0, v_max=V, a_max=A)
    with pytest.raises(InfeasibleError):
        blend_into(old, {1: (0.0, 0.0)}, 0.5, v_max=V, a_max=A)


@settings(max_examples=10, deadline=None)
@given(k=st.integers(2, 6), seed=st.integers(0, 10_000), frac=st.floats(0.05, 0.95))
def test_transition_blends_only_when_that_arrives_first(k: int, seed: int, frac: float) -> None:
    topo, pos = random_swarm(k, seed, r_c=R_C, spread=0.9)
    rng = np.random.default_rng(seed)
    try:
        d1 = plan(topo, pos, tuple(rng.uniform(-250, 250, 2)))
        d2 = plan(topo, d1, tuple(rng.uniform(-250, 250, 2)))
    except PlannerError:
        return
    old = course(pos, d1, t_dep=0.0, v_max=V, a_max=A)
    t0 = frac * old.t_end
    tr = transition(old, d2, t0, v_max=V, a_max=A)
    assert tr is not None
    stop = brake(old, t0)
    braked_end = course(stop.final, d2, t_dep=stop.t_end, v_max=V, a_max=A).t_end
    assert tr.t_end <= braked_end + 1e-9
    check_motion(tr.motion, topo, 0.0, tr.motion.t_end)
    if tr.then is not None:
        assert tr.reason and tr.motion == stop
        check_motion(tr.then, topo, tr.then.profile.t_dep, tr.then.t_end)


@settings(max_examples=40, deadline=None)
@given(
    length=st.floats(0.5, 500.0),
    v=st.floats(1.0, 20.0),
    a=st.floats(0.5, 5.0),
    frac=st.floats(0.0, 1.0),
)
def test_flying_start_profiles_keep_their_limits(
    length: float, v: float, a: float, frac: float
) -> None:
    v0 = frac * min(v, math.sqrt(2 * a * length) * (1 - 1e-9))
    p = Profile(3.0, length, v, a, v0=v0)
    ts = np.linspace(3.0, p.t_end, 2001)
    s = np.array([p.progress(float(t))[0] for t in ts])
    rate = np.array([p.progress(float(t))[1] for t in ts])
    acc = np.array([p.acceleration(float(t)) for t in ts])
    assert np.all(np.diff(s) >= -1e-12) and s[-1] == 1.0
    assert np.all(rate * length <= v * (1 + 1e-9)) and np.all(
        np.abs(acc) * length <= a * (1 + 1e-9)
    )
    # the rate is the integral of the acceleration, and s the integral of the rate
    dt = ts[1] - ts[0]
    assert np.allclose(
        np.cumsum(acc[:-1]) * dt * length, rate[1:] * length - v0, atol=a * dt * 4 + 1e-6
    )
    assert p.progress(3.0 + 1e-9)[1] * length == pytest.approx(v0, abs=a * 1e-8 + 1e-9)
    assert p.progress(p.t_end - 1e-9)[1] * length == pytest.approx(0.0, abs=a * 1e-8 + 1e-9)


def test_a_decided_blends_halt_time_is_computed_once_for_every_agent_that_builds_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every agent builds the decided blend from the decision, and a host runs many agents in
    one process: the 40 ms halt time (K = 50) is computed once per motion, not per agent."""
    import planner.blend as pb

    calls: list[float] = []
    real = pb._halt_time

    def counted(motion: pb.Motion, a_limit: float | None) -> float:
        calls.append(1.0)
        return real(motion, a_limit)

    monkeypatch.setattr(pb, "_halt_time", counted)
    monkeypatch.setattr(pb, "_HALTS", pb._Memo(16))  # (nothing remembered from other tests)

    def build(dx: float) -> pb.Blend:
        old = pb.course({0: (0.0, 0.0), 1: (60.0, 0.0)}, {0: (200.0, 0.0), 1: (260.0, 0.0)},
                        t_dep=0.0, v_max=10.0, a_max=2.0)  # fmt: skip
        b = pb.blend_into(old, {0: (150.0, 30.0 + dx), 1: (210.0, 30.0 + dx)}, 10.0,
                          v_max=10.0, a_max=2.0)  # fmt: skip
        assert isinstance(b, pb.Blend)
        return b

    first, again, other = build(0.0), build(0.0), build(5.0)
    assert first is not again and first == again
    n = len(calls)
    t = pb.halt_time(first)  # (the search in blend_into may have asked it already)
    m = len(calls)
    assert m <= n + 1
    assert pb.halt_time(again) == t and len(calls) == m, "an equal blend is not computed again"
    assert pb.halt_time(other) == real(other, None) and len(calls) > m
    assert t == real(first, None), "the remembered value is the function's"

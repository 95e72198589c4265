"""A hold during a blend (issue 15): every UAV halts its own part, on one clock, within the limits.

Each UAV halts its own restriction of the swarm's blend (``Blend.only``, as
``Committed.leg`` gives it to the agent), from the same hold instant, anywhere
in the blend's window or after it; together the halts must keep every Ẽ edge
within r_c - margin at every instant, keep the speed and the blend's
acceleration limit (``A_HEADROOM * a_max``), join the blend with continuous
velocity and stop on the blended path.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import Topology
from planner.blend import (
    A_HEADROOM,
    HALT_CAP,
    Blend,
    Halt,
    blend_into,
    breakpoints,
    course,
    halt,
    halt_time,
    sample,
)

from .swarms import chained_plans

R_C, R_S, MARGIN, V, A = 70.0, 50.0, 5.0, 12.0, 2.0
A_LIM = A_HEADROOM * A


def halts_of(b: Blend, t_b: float) -> dict[int, Halt]:
    """Each UAV's halt of its own part of ``b`` from ``t_b`` (what each agent flies on a hold)."""
    return {u: halt(b.only([u]), t_b) for u in b.ids}


def check_halts(b: Blend, topo: Topology, t_b: float) -> None:
    """Edges, speed, acceleration, continuity at the hold and the stop on the path."""
    halts = halts_of(b, t_b)
    assert len({h.stop_s for h in halts.values()}) == 1, "one clock for every UAV"
    t_end = max(h.t_end for h in halts.values())
    ts = np.linspace(t_b, t_end + 0.5, 1200)
    cuts = [x for h in halts.values() for x in breakpoints(h.motion) if t_b < x < t_end]
    ts = np.unique(np.concatenate([ts, np.array(cuts), np.array(cuts) + 1e-7]))
    P, Vel, Acc = {}, {}, {}
    for u, h in halts.items():
        _, p, v, a = sample(h, ts)
        P[u], Vel[u], Acc[u] = p[0], v[0], a[0]
    for a_, b_ in topo.edges:
        d = np.hypot(*(P[a_] - P[b_]).T)
        assert d.max() <= R_C - MARGIN + 1e-6, f"edge ({a_}, {b_}) halts at {d.max():.3f} m"
    for u in halts:
        speed = float(np.hypot(*Vel[u].T).max())
        accel = float(np.hypot(*Acc[u].T).max())
        assert speed <= V * (1 + 1e-3), f"UAV {u}: speed {speed:.4f} m/s"
        assert accel <= A_LIM * (1 + 1e-3), f"UAV {u}: acceleration {accel:.4f} m/s²"
        (p0, v0), (p1, v1) = b.setpoint(u, t_b - 1e-6), halts[u].setpoint(u, t_b + 1e-6)
        assert math.dist(p0, p1) <= 2 * V * 1e-6 + 1e-9
        assert math.dist(v0, v1) <= 2 * A_LIM * 1e-6 + 1e-9, "velocity continuous at the hold"
        stop, rest = halts[u].setpoint(u, t_end + 1.0)
        assert rest == (0.0, 0.0)
        on_path = b.setpoint(u, halts[u].clock(t_end + 1.0)[0])[0]
        assert math.dist(stop, on_path) < 1e-9, "stopped on the blended path"
    assert t_end - t_b <= HALT_CAP * V / A + 1e-9


@settings(max_examples=25, deadline=None)
@given(
    k=st.integers(2, 7),
    seed=st.integers(0, 10_000),
    frac=st.floats(0.02, 0.98),
    hold=st.floats(0.0, 1.3),
    nested=st.floats(0.0, 1.0),
)
def test_a_hold_at_any_instant_of_a_blend_halts_within_the_topology_and_the_limits(
    k: int, seed: int, frac: float, hold: float, nested: float
) -> None:
    chain = chained_plans(k, seed, r_c=R_C, r_s=R_S, margin=MARGIN)
    if chain is None:
        return  # TP3 gave up: nothing to fly
    topo, pos, (d1, d2, d3) = chain
    old = course(pos, d1, t_dep=0.0, v_max=V, a_max=A)
    b = blend_into(old, d2, frac * old.t_end, v_max=V, a_max=A)
    if not isinstance(b, Blend):
        return  # braked, or at rest: no blend to hold in
    # the hold instant: in the window (hold < 1), or after it on the new course
    check_halts(b, topo, b.t0 + hold * b.duration_s)
    b2 = blend_into(b, d3, b.t0 + nested * b.duration_s, v_max=V, a_max=A)
    if isinstance(b2, Blend):  # a blend of a blend, held in its window
        check_halts(b2, topo, b2.t0 + hold * b2.duration_s)


def test_a_blend_restricted_to_one_uav_halts_on_the_whole_swarms_clock() -> None:
    old = course(
        {0: (0.0, 0.0), 1: (0.0, 30.0)}, {0: (300.0, 0.0), 1: (40.0, 30.0)},
        t_dep=0.0, v_max=V, a_max=A,
    )  # fmt: skip
    b = blend_into(old, {0: (350.0, 40.0), 1: (60.0, 70.0)}, 12.0, v_max=V, a_max=A)
    assert isinstance(b, Blend)
    whole = halt_time(Blend(b.old, b.new, b.t0, b.duration_s))
    alone = halt_time(Blend(b.old.only([1]), b.new.only([1]), b.t0, b.duration_s))
    assert alone < whole  # UAV 1's short leg alone would stop on another clock
    assert b.only([1]).halt_s == b.halt_s == whole
    assert halt(b.only([1]), 13.0).stop_s == halt(b, 13.0).stop_s


@settings(max_examples=40, deadline=None)
@given(
    k=st.integers(2, 7),
    seed=st.integers(0, 10_000),
    frac=st.floats(0.02, 0.98),
    nested=st.floats(0.0, 1.0),
    lead=st.floats(0.5, 6.0),
    hold=st.floats(0.0, 1.0),
)
def test_a_blend_decided_ahead_is_the_running_motion_until_it_departs_and_halts_from_any_instant(
    k: int, seed: int, frac: float, nested: float, lead: float, hold: float
) -> None:
    """Decided at ``t_dec``, departing ``lead`` later (the agent's departure lead): the
    windows open at ``t_dec`` are kept (``flown_from``), so a window that closes before
    the departure is not replaced by its course ahead of time, and a hold from any
    instant after the decision halts that one motion within the limits (its stop time
    is sampled from the earliest window on)."""
    chain = chained_plans(k, seed, r_c=R_C, r_s=R_S, margin=MARGIN)
    if chain is None:
        return
    topo, pos, (d1, d2, d3) = chain
    old = course(pos, d1, t_dep=0.0, v_max=V, a_max=A)
    b = blend_into(old, d2, frac * old.t_end, v_max=V, a_max=A)
    if not isinstance(b, Blend):
        return
    t_dec = b.t0 + nested * b.duration_s
    b2 = blend_into(b, d3, t_dec + lead, v_max=V, a_max=A, flown_from=t_dec)
    if not isinstance(b2, Blend):
        return
    ts = np.linspace(t_dec, b2.t0, 200)
    _, p_run, _, _ = sample(b, ts)
    _, p_new, _, _ = sample(b2, ts)
    assert np.abs(p_run - p_new).max() < 1e-9, "the running motion until the departure"
    running_end = max(t_dec, min(b2.t0, b.t0 + b.duration_s))  # the running window, flown on
    check_halts(b2, topo, t_dec + hold * (running_end - t_dec))
    check_halts(b2, topo, t_dec + hold * (b2.t0 + b2.duration_s - t_dec))

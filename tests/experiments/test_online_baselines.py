"""TPMP-recfg and online STBA: Ẽ holds at every breakpoint across switches; STBA ends its phases."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.online import simulate
from experiments.scenario import generate
from planner import Topology


def in_force(topologies: list[tuple[float, Topology]], t: float) -> list[Topology]:
    """The trees that must hold at time ``t``: both of them at a switch instant."""
    out = []
    for k, (start, topo) in enumerate(topologies):
        end = topologies[k + 1][0] if k + 1 < len(topologies) else math.inf
        if start <= t <= end:
            out.append(topo)
    return out


@settings(max_examples=8, deadline=None)
@given(k=st.integers(3, 40), m=st.integers(12, 30), seed=st.integers(0, 10_000))
def test_recfg_switches_keep_feasibility_at_every_breakpoint(k: int, m: int, seed: int) -> None:
    sc = generate(k, m, seed, mean_interval_s=3.0)
    res = simulate(sc, algorithm="recfg", recfg_every=5)
    assert res.topologies[0] == (0.0, sc.topology)
    assert res.metrics["reconfigurations"] == len(res.topologies) - 1
    times = [p[0] for p in res.trajectories[sc.topology.ids[0]]]
    for i, t in enumerate(times):
        at = {u: (tr[i][1], tr[i][2]) for u, tr in res.trajectories.items()}
        for topo in in_force(res.topologies, t):
            assert not topo.violations(at, sc.r_c), f"edge broken at t={t}"
    for plan in res.plans:  # every leg keeps the tree in force when it departs
        topo = in_force(res.topologies, plan.t_dep)[-1]
        for s in (0.0, 0.5, 1.0):
            assert not topo.violations(plan.positions(plan.t_dep + s * plan.t_move), sc.r_c)
    assert res.metrics["covered"] + res.metrics["given_up"] == m


def test_recfg_reconfigures_every_ten_covered_targets() -> None:
    sc = generate(25, 40, 3)
    res = simulate(sc, algorithm="recfg")
    assert 1 <= res.metrics["reconfigurations"] <= res.metrics["covered"] // 10
    assert res.metrics["mean_coverage_time"] <= res.metrics["end_time"]


def test_online_stba_covers_each_target_at_its_phase_end() -> None:
    sc = generate(30, 25, 5)
    res = simulate(sc, algorithm="stba")
    assert res.metrics["covered"] == 25 and res.topologies == []
    for t in res.targets:
        tr = res.trajectories[t["covered_by"]]
        at = next(p for p in tr if p[0] == t["phase_end"])
        assert math.dist(at[1:], (t["x"], t["y"])) <= sc.r_s + 1e-6
    for ph, t in zip(res.phases, res.targets, strict=True):
        assert ph["online"] >= 1 and ph["n_i"] <= ph["online"]
        assert t["phase_end"] >= t["appeared"]

"""System test (issue 15): a flying swarm folds three targets in, 2 s apart, without stopping.

Real ``tpmp sitl`` and ``tpmp agent`` processes over UDP and Zenoh on loopback
(:mod:`tests.agent.swarm_proc`). A first target sets the swarm flying; then
three targets arrive 2 s apart. Every fold must blend (no decision brakes,
no ``braked_transition`` event), the swarm must not come to rest between them
(from the velocities the UAVs report), every target must be covered, and no Ẽ
edge may pass ``r_c`` in the mock's ground truth.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from agent.messages import Decision, State

from .swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(400)]

REST_M_S = 0.5
"""A UAV reporting less than this is at rest (the agent's ``rest_speed_m_s``)."""


def test_three_targets_2_s_apart_fold_in_without_stopping(tmp_path: Path) -> None:
    sw0 = Swarm(small_swarm(5, 7), tmp_path, v_max=12.0, a_max=2.0)
    assert "blend = true" in sw0.files.swarm.read_text() and sw0.cfg.blend  # (the default)
    with sw0 as sw:
        sw.wait(sw.ready, 90, "every agent in formation")
        home = [sw.cfg.formation[u] for u in sw.cfg.topology.ids]
        cx = sum(p[0] for p in home) / len(home)
        cy = sum(p[1] for p in home) / len(home)
        first = sw.submit(cx + 380.0, cy)
        assert first.accepted, first
        sw.wait(
            lambda: any(isinstance(m, State) and math.hypot(m.vx, m.vy) > 6.0 for m in sw.received),
            30,
            "the swarm flying",
        )
        ids = [first.target_id]
        for dx, dy in ((350.0, 45.0), (400.0, -40.0), (330.0, 20.0)):
            reply = sw.submit(cx + dx, cy + dy)
            assert reply.accepted, reply
            ids.append(reply.target_id)
            t_next = time.time() + 2.0
            while time.time() < t_next:
                sw.pump(0.1)
        sw.wait(lambda: set(ids) <= set(sw.statuses("covered")), 200, "every target covered")
        for _ in range(10):
            sw.pump(0.1)

        decisions: dict[int, Decision] = {}
        for m in sw.received:
            if isinstance(m, Decision) and m.outcome == "committed":
                decisions.setdefault(m.r, m)
        plans = [decisions[r] for r in sorted(decisions)]
        folds = [d for d in plans if d.target_id in ids[1:]]
        print(
            "folds:",
            [(d.target_id, round(d.blend_s, 2), d.t_brake) for d in folds],
            "braked events:",
            len(sw.events("braked_transition")),
        )
        assert {d.target_id for d in folds} == set(ids[1:]), "every target folded in mid-flight"
        assert all(d.t_brake == 0.0 for d in plans), "no plan braked the swarm to rest"
        assert any(d.blend_s > 0 for d in folds), "the folds blend"
        assert not sw.events("braked_transition")
        assert not sw.events("hold")

        # between the first departure's ramp and the last fold's blend, someone always flies
        t_from = plans[0].t_dep + 3.0
        last = folds[-1]
        t_to = last.t_dep + last.blend_s
        speeds: dict[int, float] = {}  # the swarm's fastest reported speed per 0.25 s bucket
        for m in sw.received:
            if isinstance(m, State) and t_from <= m.t <= t_to:
                k = int((m.t - t_from) / 0.25)
                speeds[k] = max(speeds.get(k, 0.0), math.hypot(m.vx, m.vy))
        assert len(speeds) >= int((t_to - t_from) / 0.25) - 1, "states all along"
        slowest = min(speeds.values())
        print(f"slowest swarm speed between the folds: {slowest:.2f} m/s")
        assert slowest > REST_M_S, f"the swarm came to rest ({slowest:.2f} m/s)"
        # and no moving UAV stopped either: each one that flies keeps flying until t_to
        per_uav: dict[int, list[float]] = {}
        for m in sw.received:
            if isinstance(m, State) and t_from <= m.t <= t_to:
                per_uav.setdefault(m.uav, []).append(math.hypot(m.vx, m.vy))
        for u, vs in per_uav.items():
            if max(vs) > 2.0:
                assert min(vs) > REST_M_S, f"UAV {u} came to rest ({min(vs):.2f} m/s)"

        longest, when = sw.longest_live_edge()
        print(f"longest edge in ground truth: {longest:.2f} m (r_c = {sw.cfg.r_c:g} m)")
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m at {when:.1f}"

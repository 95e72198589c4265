"""System test (issue 15 §2): a flying swarm goes round an obstacle circle, never through it.

Real ``tpmp sitl`` and ``tpmp agent`` processes over UDP and Zenoh on loopback
(:mod:`tests.agent.swarm_proc`), five UAVs, ``[swarm] obstacles`` with one
circle straight between the formation and a target. The target must be
covered by a route (``routed`` event, legs decided one by one), the mock's
ground truth of every UAV must stay outside the circle at every sample, and
no Ẽ edge may pass ``r_c`` in ground truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent.config import load
from agent.messages import Decision

from .swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(500)]

R_M = 35.0
"""The circle's configured (safe) radius."""

TRACKING_M = 1.0
"""What of the safe radius the airframes' tracking may use. TP3 may put a destination on a
circle (the paper's movable areas end there; here UAV 4's does), and an airframe at rest there
jitters about it: the ground truth must stay farther than ``R_M - TRACKING_M`` from the
centre, so a configured radius is the obstacle's own plus this (docs/interpretations.md)."""


def test_a_circle_between_the_formation_and_the_target_is_flown_round(tmp_path: Path) -> None:
    sw0 = Swarm(small_swarm(5, 7), tmp_path, v_max=12.0, a_max=2.0)
    home = [sw0.cfg.formation[u] for u in sw0.cfg.topology.ids]
    cx = sum(p[0] for p in home) / len(home)
    cy = sum(p[1] for p in home) / len(home)
    ox, oy = cx + 200.0, cy
    assert all(math.dist(p, (ox, oy)) > R_M + 20.0 for p in home)
    toml = sw0.files.swarm.read_text()
    line = f"obstacles = [{{ x = {ox:.2f}, y = {oy:.2f}, r = {R_M} }}]\n"
    sw0.files.swarm.write_text(toml.replace("[swarm]\n", "[swarm]\n" + line, 1))
    sw0.cfg = load(sw0.files.swarm)
    assert len(sw0.cfg.obstacles) == 1
    with sw0 as sw:
        sw.wait(sw.ready, 90, "every agent in formation")
        reply = sw.submit(cx + 400.0, cy)
        assert reply.accepted, reply
        tid = reply.target_id
        sw.wait(lambda: tid in sw.statuses("covered"), 300, "the target covered")
        for _ in range(10):
            sw.pump(0.1)

        legs: dict[int, Decision] = {}
        for m in sw.received:
            if isinstance(m, Decision) and m.target_id == tid:
                legs.setdefault(m.r, m)
        flown = [legs[r] for r in sorted(legs)]
        print("legs:", [(d.r, d.outcome, d.reason) for d in flown])
        assert sw.events("routed"), "the straight legs would have crossed the circle"
        assert len(flown) >= 3 and flown[-1].outcome == "committed"
        assert not sw.events("decision_refused") and not sw.events("hold")

        closest = min((math.dist((x, y), (ox, oy)), t, u) for t, u, x, y in sw.truth.samples)
        print(
            f"closest to the circle's centre in ground truth: {closest[0]:.2f} m "
            f"(UAV {closest[2]}, r = {R_M:g} m), {len(sw.truth.samples)} samples"
        )
        assert closest[0] >= R_M - TRACKING_M, f"UAV {closest[2]} entered the circle"
        longest, when = sw.longest_live_edge()
        print(f"longest edge in ground truth: {longest:.2f} m (r_c = {sw.cfg.r_c:g} m)")
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m at {when:.1f}"

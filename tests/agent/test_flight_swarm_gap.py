"""A companion-link gap while a plan is flown: the swarm holds in time and no Ẽ edge breaks.

Real `tpmp sitl` (strict ArduPilot flavour), `tpmp agent`s and a ground-station
session. The highest-degree UAV's MAVLink link goes silent mid-leg. Its vehicle
flies on along the last setpoint for GUID_TIMEOUT (lowered by the agent from
ArduCopter's 3 s), then brakes; its agent sees the gap after
``position_silence_s`` of missing position reports, not the 3 s heartbeat
timeout, and the swarm holds on the common halt at about the same time.

- A short gap (2 s): the agent resumes as a member, the target is covered.
- A long gap (8 s, past ``autopilot_fail_s`` = 6 s from the last report):
  the agent leaves with reason ``autopilot``, the swarm recovers around it and
  covers the target. The UAV stays out once its link is back, until its agent
  is restarted with ``--join``: then it joins again.

Ground truth (the mock's true positions) keeps every edge in force within r_c.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from agent.messages import Decision, Leaving
from sitl_mock import control_request

from .swarm_proc import Swarm, small_swarm
from .test_swarm_topology import assert_ground_truth, fly_and_wait_mid_flight, recovered

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(600)]

SHORT_GAP_S, LONG_GAP_S = 2.0, 8.0
"""Sim seconds of silence on the link (speedup 1: wall seconds too)."""


def gap(sw: Swarm, uav: int, duration_s: float) -> float:
    """Silence UAV ``uav``'s MAVLink link (both ways) for ``duration_s``; when it began."""
    t = time.time()
    fault = {"op": "fault", "vehicle": sw.info.uavs.index(uav), "fault": "link-loss",
             "duration_s": duration_s}  # fmt: skip
    reply = control_request(sw.control_port, fault)
    assert reply["ok"], reply
    return t


def test_link_gaps_mid_plan_hold_in_time_a_short_one_resumes_a_long_one_leaves(
    tmp_path: Path,
) -> None:
    with Swarm(small_swarm(5, 23), tmp_path, flavour="ardupilot") as sw:
        sw.wait(sw.ready, 120, "every agent in formation")
        topo = sw.cfg.topology
        gapped = max(topo.ids, key=topo.degree)

        # -- a short gap mid-leg: seen from the missing positions, then resumed
        tid = fly_and_wait_mid_flight(sw, 260.0, 200.0)
        t_gap = gap(sw, gapped, SHORT_GAP_S)
        seen = sw.wait_event("link_lost", gapped, 10, "the gap seen", since=t_gap)
        assert "no position report" in seen.text, seen
        print(f"short gap seen after {seen.t - t_gap:.2f} s: {seen.text}")
        sw.wait(lambda: tid in sw.statuses("covered"), 180, f"target {tid} covered after it")
        assert not [m for m in sw.received if isinstance(m, Leaving) and m.uav == gapped]
        assert not sw.events("taken_over"), "a gap takes nothing over"

        # -- a long gap mid-leg: past autopilot_fail_s, the UAV leaves; the swarm recovers
        tid = fly_and_wait_mid_flight(sw, -60.0, -180.0)
        sw.exits_ok.add(gapped)
        t_gap = gap(sw, gapped, LONG_GAP_S)

        def left() -> Leaving | None:
            return next((m for m in sw.received if isinstance(m, Leaving) and m.uav == gapped
                         and m.t >= t_gap), None)  # fmt: skip

        sw.wait(lambda: left() is not None, 20, f"UAV {gapped} leaving after the long gap")
        note = left()
        assert note is not None and note.reason == "autopilot", note
        silent = note.t - t_gap
        print(f"long gap: left after {silent:.2f} s of silence")
        period = 1.0 / sw.cfg.link.position_hz  # the last report came up to one before the gap
        assert silent >= sw.cfg.timing.autopilot_fail_s - period, "not before autopilot_fail_s"
        d = recovered(sw, f"UAV {gapped} left", 90)
        assert gapped not in d.members and len(d.members) == 4, d.members
        sw.wait(lambda: tid in sw.statuses("covered"), 180, f"target {tid} covered by the four")

        # -- back only by --join: the link is back, yet the UAV stays out until restarted so
        members = [m.members for m in sw.received if isinstance(m, Decision) and m.members]
        assert gapped not in members[-1], "it did not rejoin by itself"
        sw.kill_agent(gapped)
        sw.start_agent(gapped, join=True)
        joined = recovered(sw, f"UAV {gapped} joined", 180)
        assert gapped in joined.members and len(joined.members) == 5, joined.members
        assert_ground_truth(sw)

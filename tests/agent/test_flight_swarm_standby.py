"""No surprise take-off, live: `autostart = false` agents wait in standby for `tpmp gcs command`.

Real `tpmp sitl` (strict ArduPilot: silent until asked, no fix for the first
seconds), five `tpmp agent`s and the real `tpmp gcs command takeoff` CLI as a
subprocess. Every agent connects, gets its fix and reports ``standby`` (state
and event); none sends its vehicle an arm command (from the mock's record)
until the ground station says so. ``--uav N`` launches that one only; the
command for all launches the rest, and the swarm reaches its formation with
no Ẽ edge over r_c in ground truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load
from agent.messages import State
from sitl_mock import control_request

from .swarm_proc import Swarm, small_swarm
from .test_swarm_topology import assert_ground_truth, gcs

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def arm_commands(sw: Swarm, index: int, since: float = 0.0) -> list[dict[str, object]]:
    """The arm/disarm commands vehicle ``index`` received since ``since`` (wall clock)."""
    record = control_request(sw.control_port, {"op": "received", "vehicle": index,
                                              "since_wall_s": since, "limit": 400})  # fmt: skip
    assert record["ok"], record
    return [e for e in record["entries"] if e["command"] == ARM]


def phase(sw: Swarm, uav: int, since: float = 0.0) -> str | None:
    """The latest phase UAV ``uav`` reported after ``since``."""
    s = next((m for m in reversed(sw.received) if isinstance(m, State) and m.uav == uav), None)
    return s.phase if s is not None and s.t >= since else None


def test_standby_until_gcs_command_takeoff_one_uav_then_all(tmp_path: Path) -> None:
    sw = Swarm(small_swarm(5, 29), tmp_path, flavour="ardupilot")
    text = sw.files.swarm.read_text()
    assert "autostart = true" in text
    sw.files.swarm.write_text(text.replace("autostart = true", "autostart = false"))
    sw.cfg = load(sw.files.swarm)
    assert not sw.cfg.autostart
    with sw:  # its session listens from before the agents start: none of the events is missed
        uavs = list(sw.cfg.topology.ids)
        sw.wait(lambda: all(phase(sw, u) == "standby" for u in uavs), 120, "all in standby")
        assert {e.uav for e in sw.events("standby")} == set(uavs), "announced as events"
        t_standby = time.time()
        sw.wait(lambda: time.time() > t_standby + 3.0, 10, "a while in standby")
        status = control_request(sw.control_port, {"op": "status"})["vehicles"]
        for u in uavs:
            i = sw.info.uavs.index(u)
            assert arm_commands(sw, i) == [], f"UAV {u} was sent an arm command in standby"
            assert not status[i]["armed"] and status[i]["landed"] != "IN_AIR", status[i]
            assert phase(sw, u, t_standby) == "standby"

        first = uavs[-1]
        out = gcs(sw, "command", "takeoff", "--uav", str(first), timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        t_one = time.time()
        sw.wait(lambda: phase(sw, first, t_one) == "ready", 120, f"UAV {first} in formation")
        assert any(e.uav == first for e in sw.events("takeoff"))
        assert arm_commands(sw, sw.info.uavs.index(first)), "armed once told"
        for u in uavs:
            if u != first:
                assert arm_commands(sw, sw.info.uavs.index(u)) == [], f"UAV {u} armed unasked"
                assert phase(sw, u, t_one) == "standby", f"UAV {u} left standby unasked"

        out = gcs(sw, "command", "takeoff", timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        sw.wait(sw.ready, 150, "every agent in formation")
        for u in uavs:
            assert arm_commands(sw, sw.info.uavs.index(u)), f"UAV {u} never armed"
        status = control_request(sw.control_port, {"op": "status"})["vehicles"]
        assert all(v["armed"] for v in status)
        assert_ground_truth(sw)

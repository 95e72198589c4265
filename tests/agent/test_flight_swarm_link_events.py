"""A five-UAV swarm on the strict ArduPilot mock: standby until told, then link events in flight.

Real `tpmp sitl` (strict ArduPilot: silent until asked, no fix for the first
seconds), five `tpmp agent`s, a ground-station session and the real `tpmp gcs
command takeoff` CLI as a subprocess. One swarm serves both parts: each
start-up costs the suite a quarter of a minute.

No surprise take-off: with ``autostart = false`` every agent connects, gets
its fix and reports ``standby`` (state and event); none sends its vehicle an
arm command (from the mock's record) until the ground station says so.
``--uav N`` launches that one only; the command for all launches the rest,
and the swarm reaches its formation.

Then one vehicle's link goes silent for a few seconds (the radio, not the
autopilot: it keeps flying and keeps its streams); another vehicle's
autopilot reboots in flight (a watchdog reset: it comes back armed in its
boot mode, holding, with its streams forgotten). From the mock's own record:
both agents ask for their telemetry again after the event
(SET_MESSAGE_INTERVAL from the one still flying its vehicle,
REQUEST_DATA_STREAM from the one whose vehicle is no longer its to command).
The first agent resumes as a member; the second leaves with reason
``autopilot`` and commands nothing more; the swarm recovers around it with no
Ẽ edge in force over r_c in ground truth, and a target sent afterwards is
covered.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load
from agent.messages import Leaving, State
from sitl_mock import control_request

from .swarm_proc import Swarm, small_swarm
from .test_swarm_topology import assert_ground_truth, gcs, inner, recovered

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(600)]

GAP_S = 5.0
"""Sim seconds of silence on the link (speedup 1: wall seconds too)."""
COMMANDS = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT"}
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def from_agent(sw: Swarm, index: int, since: float) -> dict[str, Any]:
    """What vehicle ``index`` received from its agent (component 191) since ``since``."""
    record = control_request(sw.control_port, {"op": "received", "vehicle": index,
                                              "since_wall_s": since, "limit": 400})  # fmt: skip
    assert record["ok"], record
    kinds = {c[4]: 0 for c in record["counts"] if c[3] == 191}
    for c in record["counts"]:
        if c[3] == 191:
            kinds[c[4]] += c[5]
    commands = [e["command"] for e in record["entries"] if e["compid"] == 191]
    return {"kinds": kinds, "commands": commands}


def interval_asked(sw: Swarm, index: int, since: float) -> bool:
    """SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT reached the vehicle since ``since``."""
    record = control_request(sw.control_port, {"op": "received", "vehicle": index,
                                              "since_wall_s": since, "limit": 400})  # fmt: skip
    return any(
        e["compid"] == 191
        and e["command"] == mav.MAV_CMD_SET_MESSAGE_INTERVAL
        and e["params"][0] == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        for e in record["entries"]
    )


def latest_state(sw: Swarm, uav: int) -> State | None:
    return next((m for m in reversed(sw.received) if isinstance(m, State) and m.uav == uav), None)


def arm_commands(sw: Swarm, index: int, since: float = 0.0) -> list[dict[str, object]]:
    """The arm/disarm commands vehicle ``index`` received since ``since`` (wall clock)."""
    record = control_request(sw.control_port, {"op": "received", "vehicle": index,
                                              "since_wall_s": since, "limit": 400})  # fmt: skip
    assert record["ok"], record
    return [e for e in record["entries"] if e["command"] == ARM]


def phase(sw: Swarm, uav: int, since: float = 0.0) -> str | None:
    """The latest phase UAV ``uav`` reported after ``since``."""
    s = latest_state(sw, uav)
    return s.phase if s is not None and s.t >= since else None


def standby_until_gcs_command_takeoff_one_uav_then_all(sw: Swarm) -> None:
    """The swarm stands by until told; ``--uav N`` launches N alone, then the rest follow."""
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


def link_gap_then_reboot_in_flight(sw: Swarm) -> None:
    """A link gap the agent rides out, then a reboot it leaves over; nobody wedged."""
    topo = sw.cfg.topology
    rebooted = inner(topo, set())
    gapped = next(u for u in sorted(topo.ids) if u != rebooted)
    gi, ri = sw.info.uavs.index(gapped), sw.info.uavs.index(rebooted)

    # -- the link gap: the agent asks again, keeps its vehicle, and resumes
    t_gap = time.time()
    fault = {"op": "fault", "vehicle": gi, "fault": "link-loss", "duration_s": GAP_S}
    reply = control_request(sw.control_port, fault)
    assert reply["ok"], reply
    t_back = t_gap + GAP_S
    sw.wait(lambda: time.time() > t_back and interval_asked(sw, gi, t_back), 20,
            "telemetry asked for again after the gap")  # fmt: skip

    def resumed() -> bool:
        s = latest_state(sw, gapped)
        return s is not None and s.t > t_back + 1.0 and s.phase == "ready"

    sw.wait(resumed, 20, f"UAV {gapped} reporting ready again after the gap")
    assert not [e for e in sw.events("taken_over") if e.uav == gapped], "the gap took nothing"
    after_gap = from_agent(sw, gi, t_back + 1.0)
    assert "SET_POSITION_TARGET_GLOBAL_INT" in after_gap["kinds"], "setpoints again"

    # -- the reboot in flight: the vehicle is no longer the agent's; it leaves cleanly
    t_reboot = time.time()
    assert control_request(sw.control_port, {"op": "reboot", "vehicle": ri})["ok"]
    sw.out[rebooted] = t_reboot
    sw.exits_ok.add(rebooted)

    event = sw.wait_event("taken_over", rebooted, 20, "the reboot noticed and announced")
    print(f"reboot noticed after {event.t - t_reboot:.2f} s: {event.text}")
    d = recovered(sw, f"UAV {rebooted} left", 90)
    note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == rebooted)
    assert note.reason == "autopilot", note
    assert rebooted not in d.members and gapped in d.members, d.members
    print(f"reboot to recovered: {d.t_switch - t_reboot:.1f} s")

    def streams_again() -> bool:
        kinds = from_agent(sw, ri, event.t)["kinds"]
        return "REQUEST_DATA_STREAM" in kinds

    sw.wait(streams_again, 20, "telemetry asked for again after the reboot (by message)")
    quiet = from_agent(sw, ri, event.t + 0.2)
    assert not set(quiet["kinds"]) & COMMANDS, quiet  # never a command to a vehicle not ours

    # -- nobody wedged: the next target is covered by the four left
    ids = [sw.submit(x, y).target_id for x, y in ((-110.0, 95.0),)]
    sw.wait(lambda: set(ids) <= set(sw.statuses("covered")), 240, "a target after both")
    assert_ground_truth(sw)
    status = control_request(sw.control_port, {"op": "status"})["vehicles"]
    print("rebooted vehicle after:", status[ri]["mode"], "armed", status[ri]["armed"])
    assert status[ri]["armed"], "the agent neither landed nor disarmed it"
    assert not [e for e in sw.events("taken_over") if e.uav != rebooted]


def test_standby_until_gcs_takeoff_then_a_link_gap_and_a_reboot_in_flight(tmp_path: Path) -> None:
    sw = Swarm(small_swarm(5, 23), tmp_path, flavour="ardupilot")
    text = sw.files.swarm.read_text()
    assert "autostart = true" in text
    sw.files.swarm.write_text(text.replace("autostart = true", "autostart = false"))
    sw.cfg = load(sw.files.swarm)
    assert not sw.cfg.autostart
    with sw:  # its session listens from before the agents start: no one-shot event is missed
        standby_until_gcs_command_takeoff_one_uav_then_all(sw)
        link_gap_then_reboot_in_flight(sw)

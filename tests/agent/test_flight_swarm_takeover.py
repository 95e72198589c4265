"""Operator take-over in a flying five-UAV swarm: real `tpmp sitl`, `tpmp agent`s and a GCS.

A separate MAVLink client, as a ground station would, switches one inner
vehicle to LOITER. Its agent never sends it another command, mode change or
setpoint once it has seen the new mode in the next heartbeat (from the
mock's own record), it leaves with reason ``operator``,
the swarm recovers around it with no Ẽ edge in force over r_c in ground
truth, and the next targets are covered.

Then issue 14's MAVLink attack on this unsigned swarm: a stranger on loopback
force-disarms another flying vehicle with one COMMAND_LONG to its port. The
vehicle takes it (an unsigned link has no defence; the signed swarm's test
shows it dropped), and the agent notices what it did not command: it
announces the take-over, leaves with reason ``disarmed``, and the swarm
recovers around it too.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.messages import Leaving
from sitl_mock import control_request
from tests.security.stranger import Stranger

from .swarm_proc import Swarm, small_swarm
from .test_swarm_topology import assert_ground_truth, inner, recovered

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(600)]

LOITER = 5


def vehicle_port(sw: Swarm, uav: int) -> int:
    """The UDP port vehicle ``uav`` sends from (learned from its ground-truth stream)."""
    index = sw.info.uavs.index(uav)
    sw.wait(lambda: index in sw.truth.senders, 10, "vehicle address")
    return sw.truth.senders[index][1]


def test_operator_loiter_takes_one_vehicle_and_the_swarm_recovers(tmp_path: Path) -> None:
    with Swarm(small_swarm(5, 19), tmp_path, flavour="ardupilot") as sw:
        sw.wait(sw.ready, 120, "every agent in formation")
        victim = inner(sw.cfg.topology, {0})
        index = sw.info.uavs.index(victim)
        port = vehicle_port(sw, victim)
        gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190
        )
        try:
            for _ in range(10):
                gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                gcs.mav.command_long_send(
                    index + 1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0
                )
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is not None and ack.command == mav.MAV_CMD_DO_SET_MODE:
                    break
            else:
                raise AssertionError("the operator's LOITER was not acknowledged")
        finally:
            gcs.close()
        taken_at = time.time()
        sw.out[victim] = taken_at
        sw.exits_ok.add(victim)

        event = sw.wait_event("taken_over", victim, 10, "the take-over announced")
        print(f"noticed {event.t - taken_at:.2f} s after the operator's mode change")
        assert event.t - taken_at < 2.0, "noticed at the next heartbeat (1 Hz)"
        d = recovered(sw, f"UAV {victim} left", 90)
        note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == victim)
        assert note.reason == "operator"
        assert victim not in d.members
        print(f"operator take-over to recovered: {d.t_switch - taken_at:.1f} s")

        # A stranger force-disarms a flying leaf of the new topology (not the coordinator's 0).
        leaf = max(u for u in d.members if u != 0 and sum(u in e for e in d.edges) == 1)
        leaf_index = sw.info.uavs.index(leaf)
        vehicles = control_request(sw.control_port, {"op": "status"})["vehicles"]
        stranger = Stranger(vehicles[leaf_index]["udp_port"])
        disarmed_at = time.time()
        try:
            stranger.force_disarm(leaf_index + 1)
            acks = stranger.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        finally:
            stranger.close()
        assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED], acks
        sw.out[leaf] = disarmed_at
        sw.exits_ok.add(leaf)
        alarm = sw.wait_event("taken_over", leaf, 10, "the disarm noticed", since=disarmed_at - 1)
        print(f"disarm noticed {alarm.t - disarmed_at:.2f} s after the stranger's command")
        assert alarm.t - disarmed_at < 2.0, "noticed at the next heartbeat (1 Hz)"
        d2 = recovered(sw, f"UAV {leaf} left", 90)
        note = next(m for m in sw.received if isinstance(m, Leaving) and m.uav == leaf)
        assert note.reason == "disarmed", note
        assert leaf not in d2.members and victim not in d2.members
        status = control_request(sw.control_port, {"op": "status"})
        assert not status["vehicles"][leaf_index]["armed"], status["vehicles"][leaf_index]

        ids = [sw.submit(x, y).target_id for x, y in ((-120.0, 90.0), (100.0, -110.0))]
        sw.wait(lambda: set(ids) <= set(sw.statuses("covered")), 240, "the next targets covered")
        assert_ground_truth(sw)

        # the whole time since it noticed: heartbeats only, never a command or a setpoint
        record = control_request(sw.control_port, {"op": "received", "vehicle": index,
                                                  "since_wall_s": event.t + 0.2})  # fmt: skip
        assert record["ok"]
        from_agent = [c for c in record["counts"] if c[3] == 191]
        kinds = {c[4] for c in from_agent}
        assert "HEARTBEAT" in kinds, "still a polite companion"
        forbidden = {"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT"}
        assert not kinds & forbidden, kinds
        status = control_request(sw.control_port, {"op": "status"})
        print("victim's mode after the take-over:", status["vehicles"][index]["mode"])

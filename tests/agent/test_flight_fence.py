"""The operating area as each autopilot's geofence: uploaded and enabled, removed, refusals."""

from __future__ import annotations

import logging
import math
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilots import ArduPilot
from agent.config import SETPOINT_LOSS_MARGIN_S, load
from agent.flight import Flight
from agent.geo import to_geo
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base
from sitl_mock import Fleet, FleetConfig

from .link_peer import Peer, wait_until
from .swarm_proc import fast_vertical

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_the_area_is_uploaded_enabled_and_removed_on_the_ground() -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    try:
        cfg = load("config/demo.toml", ["mavlink.startup_timeout_s=8"])
        flight = Flight(cfg, 0, link)
        flight.connect()
        assert flight.failed is None and flight.fence == "enabled"
        assert peer.fence_enabled
        assert peer.params["FENCE_TYPE"] == 5, "polygon + ceiling; the circle would bite"
        assert [m.seq for m in peer.fence] == list(range(len(cfg.area)))
        for item, (x, y) in zip(peer.fence, cfg.area, strict=True):
            assert item.command == mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            assert item.param1 == len(cfg.area)
            lat, lon = to_geo(cfg.origin, x, y)
            assert (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7))
        flight.close()  # the agent stops on the ground: no trace left
        assert flight.fence == "removed" and peer.fence == [] and not peer.fence_enabled
        assert peer.params["FENCE_TYPE"] == 7, "the owner's FENCE_TYPE is back"
    finally:
        link.close()
        peer.close()


def restoring() -> bool:
    """The parameter restore a release starts is still running."""
    return any(t.name == "param-restore" and t.is_alive() for t in threading.enumerate())


def marked(peer: Peer) -> bool:
    """The peer has received the marker heartbeat (custom mode 4242)."""
    return any(
        m.get_type() == "HEARTBEAT" and m.custom_mode == 4242 for _, m, _ in list(peer.received)
    )


def fence_steps(peer: Peer) -> list[tuple[str, float]]:
    """The fence-related messages the peer received, in order, with the value each set;
    asserts that no FENCE_TYPE other than the agent's (5) was ever in force while the fence
    was enabled with the agent's polygon uploaded."""
    enabled, polygon, fence_type = False, False, 7.0
    steps: list[tuple[str, float]] = []
    for _, m, _ in list(peer.received):
        kind = m.get_type()
        if kind == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_FENCE_ENABLE:
            enabled = m.param1 == 1
            steps.append(("DO_FENCE_ENABLE", m.param1))
        elif kind == "PARAM_SET":
            if m.param_id == "FENCE_TYPE":
                fence_type = m.param_value
            elif m.param_id == "FENCE_ENABLE":
                enabled = m.param_value == 1
            steps.append((m.param_id, m.param_value))
        elif kind == "MISSION_ITEM_INT":
            polygon = True
        elif kind == "MISSION_CLEAR_ALL":
            polygon = False
            steps.append(("MISSION_CLEAR_ALL", 0.0))
        else:
            continue
        assert not (enabled and polygon and fence_type != 5), (
            f"an enabled fence half restored (FENCE_TYPE {fence_type:g}) after {steps}"
        )
    return [s for i, s in enumerate(steps) if i == 0 or s != steps[i - 1]]  # retries once


@pytest.mark.parametrize("owner_enabled", [False, True])
def test_fence_parameters_come_back_only_once_the_fence_is_off_and_cleared(
    owner_enabled: bool,
) -> None:
    """Landing (in flight) restores nothing of the fence's; stopping on the ground
    disables, clears, then puts FENCE_TYPE and then FENCE_ENABLE back."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    peer.params["FENCE_ENABLE"] = float(owner_enabled)
    try:
        flight = Flight(load("config/demo.toml", ["mavlink.startup_timeout_s=8"]), 0, link)
        flight.connect()
        assert flight.fence == "enabled"
        peer.armed = True  # in the air: landing must leave the fence whole
        flight.land()
        assert peer.params["FENCE_TYPE"] == 5 and peer.fence_enabled and peer.fence
        assert link.params.held() == ["FENCE_TYPE", "FENCE_ENABLE"]
        peer.armed = False
        wait_until(lambda: not link.telemetry.armed, 5, "disarmed in telemetry")
        flight.close()
        assert flight.fence == "removed"
        assert fence_steps(peer) == [
            ("FENCE_TYPE", 5.0), ("DO_FENCE_ENABLE", 1.0),  # on: polygon type first
            ("DO_FENCE_ENABLE", 0.0), ("MISSION_CLEAR_ALL", 0.0),  # off, then cleared
            ("FENCE_TYPE", 7.0), ("FENCE_ENABLE", float(owner_enabled)),  # the owner's back
        ]  # fmt: skip
        assert peer.params["FENCE_TYPE"] == 7 and peer.fence_enabled == owner_enabled
        assert link.params.held() == []
    finally:
        link.close()
        peer.close()


def test_a_vehicle_taken_over_keeps_the_fence_with_the_agents_parameters() -> None:
    """After a take-over the fence stays as a safety net: its FENCE_TYPE is not restored
    under it (the owner's circle could send home a vehicle out in the area)."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    try:
        flight = Flight(load("config/demo.toml", ["mavlink.startup_timeout_s=8"]), 0, link)
        flight.connect()
        assert flight.fence == "enabled"
        peer.armed = True
        flight.release()
        flight.close()
        # the restore also runs on a thread: once it has ended, a marker sent after it
        # arrives after anything it sent (one socket, in order)
        wait_until(lambda: not restoring(), 5, what="the parameter restore ended")
        mark = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 4242, 0, 3)
        link.send(mark)  # (a heartbeat: still sent after a release)
        wait_until(lambda: marked(peer), 5, what="the marker at the peer")
        assert peer.fence_enabled and peer.fence and peer.params["FENCE_TYPE"] == 5
        assert fence_steps(peer) == [("FENCE_TYPE", 5.0), ("DO_FENCE_ENABLE", 1.0)]
    finally:
        link.close()
        peer.close()


def test_a_refused_fence_is_logged_and_not_fatal(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    peer.refuse_fence = True
    try:
        flight = Flight(load("config/demo.toml", ["mavlink.startup_timeout_s=8"]), 0, link)
        flight.connect()
        assert flight.failed is None and flight.connected.is_set()
        assert flight.fence.startswith("refused") and "MAV_MISSION_DENIED" in flight.fence
        assert any("geofence not installed" in r.getMessage() for r in caplog.records)
        assert not peer.fence_enabled
    finally:
        link.close()
        peer.close()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_ardupilot_circle_fence_does_not_send_home_a_vehicle_inside_the_area() -> None:
    """400 m from home in the 1 km demo area: past ArduCopter's default 300 m circle."""
    base = free_port_base(2)
    cfg = load(
        "config/demo.toml",
        ["swarm.altitude_m=20.0", "swarm.v_max=12.0", "mavlink.startup_timeout_s=30"],
    )
    # the 400 m is the point, not the climb to 20 m and the landing: 8 m/s up, 2 m/s down
    fc = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.5,
                     params=fast_vertical("ardupilot"))  # fmt: skip
    with Fleet(fc):
        link = MavlinkLink(f"udpin://127.0.0.1:{base}", 1)
        flight = Flight(cfg, 0, link)
        try:
            flight.connect()
            assert flight.failed is None and flight.fence == "enabled", flight.fence
            # Default 7 (ceiling 100 m, circle 300 m, polygon): 20 m keeps the ceiling.
            assert link.get_param("FENCE_TYPE") == 5
            guided_timeout = link.get_param("GUID_TIMEOUT")
            flight.launch(60)
            assert flight.ready.is_set(), flight.failed
            bound = cfg.link.position_silence_s + SETPOINT_LOSS_MARGIN_S
            assert link.get_param("GUID_TIMEOUT") == pytest.approx(bound), "cut off, it stops"
            assert set(link.params.saved) == set(ArduPilot.params_changed), "as documented"
            home = flight.local()
            assert home is not None
            goal = (home[0] + (400.0 if home[0] <= 0 else -400.0), home[1])
            assert cfg.in_area(goal)
            flight.hold_at = goal
            wait_until(lambda: math.dist(flight.local() or home, home) > 380.0, 120, "400 m out")
            time.sleep(1.0)  # a breach would have switched to RTL by now
            assert flight.in_setpoint_mode(), link.telemetry.custom_mode
            flight.land()
            assert link.get_param("FENCE_TYPE") == 5, "held: the fence is up while it lands"
            assert link.get_param("GUID_TIMEOUT") == guided_timeout, "the owner's, on landing"
            wait_until(lambda: not link.telemetry.armed, 120, "landed and disarmed")
            flight.close()
            assert link.get_param("FENCE_TYPE") == 7, "the owner's FENCE_TYPE is back"
            assert link.get_param("FENCE_ENABLE") == 0, "and the owner's FENCE_ENABLE"
        finally:
            flight.close()
            link.close()

"""The agent's link against a strict firmware-like peer: real MAVLink bytes over UDP.

Start-up before the fix, a wrong system id, a vehicle that is not a copter,
the interval command refused, the companion heartbeat, ACK matching, arming
refusals, streams asked for again after a link gap and a reboot, the clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import SwarmConfig, load
from agent.errors import LinkError
from agent.flight import Flight
from agent.inbound import READER_GRACE_S
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base

from .link_peer import Peer, wait_until

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def config(*overrides: str) -> SwarmConfig:
    """The demo swarm with fast progress lines and a short start-up limit."""
    base = ["mavlink.progress_s=0.5", "mavlink.startup_timeout_s=8"]
    return load("config/demo.toml", [*base, *overrides])


@pytest.fixture
def port() -> int:
    return free_port_base(1)


@pytest.fixture
def links() -> Iterator[list[MavlinkLink | Peer]]:
    opened: list[MavlinkLink | Peer] = []
    yield opened
    for x in opened:
        x.close()


def pair(links: list[MavlinkLink | Peer], port: int, **peer_kw: object) -> tuple[MavlinkLink, Peer]:
    """The link of UAV 0 (system 1) on ``port`` and a peer that sends there."""
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port, **peer_kw)  # type: ignore[arg-type]
    links += [link, peer]
    return link, peer


def test_startup_waits_for_the_fix_with_progress_then_connects(
    links: list[MavlinkLink | Peer], port: int, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    link, peer = pair(links, port, fix_after_s=3.0)
    flight = Flight(config(), 0, link)
    t0 = time.monotonic()
    flight.connect()
    assert flight.failed is None
    assert flight.connected.is_set()
    assert time.monotonic() - t0 >= 2.5, "connected before the peer had its fix"
    assert link.telemetry.has_fix
    lines = [r.getMessage() for r in caplog.records]
    assert any("waiting for GPS fix" in m and "EKF" in m for m in lines), lines
    # every message the agent relies on was asked for by SET_MESSAGE_INTERVAL
    asked = {
        int(m.param1)
        for _, m, _ in peer.received
        if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL
    }
    for msg_id in (
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mav.MAVLINK_MSG_ID_SYS_STATUS,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_SYSTEM_TIME,
        mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ):
        assert msg_id in asked, mav.mavlink_map[msg_id].msgname
    assert not peer.commands() or mav.MAV_CMD_COMPONENT_ARM_DISARM not in peer.commands()


def test_a_wrong_system_id_names_the_heard_ids(links: list[MavlinkLink | Peer], port: int) -> None:
    link, _ = pair(links, port, sysid=2)
    links.append(Peer(agent_port=port, sysid=7))
    flight = Flight(config("mavlink.startup_timeout_s=2"), 0, link)
    flight.connect()
    assert flight.failed is not None
    assert "heard systems 2, 7 but not 1" in flight.failed


def test_a_vehicle_that_is_not_a_copter_is_refused(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    link, peer = pair(links, port, mav_type=mav.MAV_TYPE_FIXED_WING)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is not None and "FIXED_WING, not a copter" in flight.failed
    flight.launch()
    assert not flight.ready.is_set()
    assert mav.MAV_CMD_DO_SET_MODE not in peer.commands()
    assert mav.MAV_CMD_COMPONENT_ARM_DISARM not in peer.commands()


def test_refused_interval_falls_back_to_request_data_stream(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    link, peer = pair(links, port, refuse_interval=True)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is None, flight.failed
    assert "REQUEST_DATA_STREAM" in peer.kinds()


def test_companion_heartbeat_at_1_hz_from_component_191(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    link, peer = pair(links, port)
    wait_until(lambda: link.flavour is not None, 5, "heartbeat")
    time.sleep(3.2)
    beats = [
        (t, m, a)
        for t, m, a in peer.received
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191
    ]
    assert 3 <= len(beats) <= 5
    assert all(m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER for _, m, _ in beats)
    assert all(m.autopilot == mav.MAV_AUTOPILOT_INVALID for _, m, _ in beats)
    assert all(m.get_srcSystem() == 1 for _, m, _ in beats)


def test_acks_are_matched_on_command_and_target(links: list[MavlinkLink | Peer], port: int) -> None:
    link, peer = pair(links, port)
    wait_until(lambda: link.flavour is not None, 5, "heartbeat")
    link.command(mav.MAV_CMD_DO_SET_MODE, (1, 4), timeout_s=1.0, retries=2)
    peer.ack_to = (255, 190)  # the ACK of another client's command
    with pytest.raises(LinkError, match="no answer"):
        link.command(mav.MAV_CMD_DO_SET_MODE, (1, 5), timeout_s=1.0, retries=2)


def test_a_mode_undone_on_the_ground_is_set_again_but_never_when_armed(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    """ArduCopter undoes a GUIDED set in its first seconds; armed, a mode may be the operator's."""
    link, peer = pair(links, port)
    wait_until(lambda: link.flavour is not None, 5, "heartbeat")
    t0 = time.monotonic()
    peer.undo_mode_sets = 1
    link.set_mode(4, 10.0, again_s=1.0)
    assert peer.custom_mode == 4
    assert peer.commands(t0).count(mav.MAV_CMD_DO_SET_MODE) == 2
    peer.armed, peer.undo_mode_sets = True, 1
    wait_until(lambda: link.telemetry.armed, 5, "armed in the heartbeat")
    t1 = time.monotonic()
    with pytest.raises(LinkError, match="did not reach mode 5 within 2 s"):
        link.set_mode(5, 2.0, again_s=0.5)
    assert peer.commands(t1).count(mav.MAV_CMD_DO_SET_MODE) == 1


def test_arming_refused_is_retried_with_the_reason(
    links: list[MavlinkLink | Peer], port: int, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    link, peer = pair(links, port, fix_after_s=2.5)
    wait_until(lambda: link.flavour is not None, 5, "heartbeat")
    link.arm(10.0, progress_s=0.5)
    assert peer.armed
    lines = [r.getMessage() for r in caplog.records]
    assert any("arming refused: PreArm: Need Position Estimate, retrying" in m for m in lines)


@pytest.mark.parametrize("keep_streams", [False, True], ids=["ardupilot", "px4"])
def test_streams_are_asked_again_after_a_reboot(
    links: list[MavlinkLink | Peer], port: int, keep_streams: bool
) -> None:
    link, peer = pair(links, port)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is None and link.streams is not None
    first = link.streams.restarts
    wait_until(lambda: time.monotonic() - peer.boot_t > 6.0, 10, "6 s of uptime")
    t_reboot = time.monotonic()
    peer.reboot(keep_streams=keep_streams)  # ArduPilot forgets the streams, PX4 streams on
    wait_until(lambda: mav.MAV_CMD_SET_MESSAGE_INTERVAL in peer.commands(t_reboot), 6, "re-asked")
    wait_until(lambda: link.telemetry.position_t > t_reboot + 0.5, 5, "positions again")
    assert link.streams.restarts > first
    if keep_streams:
        assert link.reboots == 1, "time since boot went back: a reboot"


def test_streams_are_asked_again_after_a_link_gap(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    link, peer = pair(links, port)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is None and link.streams is not None
    first = link.streams.restarts
    peer.silent = True
    wait_until(lambda: not link.alive(), 6, "link lost")
    t_back = time.monotonic()
    peer.silent = False
    wait_until(link.alive, 5, "link back")
    wait_until(lambda: mav.MAV_CMD_SET_MESSAGE_INTERVAL in peer.commands(t_back), 5, "re-asked")
    assert link.streams.restarts > first


def test_clock_offset_past_the_limit_refuses_departure(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    link, _ = pair(links, port, clock_offset_s=2.0)
    flight = Flight(config("mavlink.clock_limit_s=0.5"), 0, link)
    flight.connect()
    wait_until(lambda: link.clock_offset_s is not None, 5, "SYSTEM_TIME")
    assert link.clock_offset_s is not None and abs(link.clock_offset_s - 2.0) < 0.2
    ok, why = flight.clock_ok()
    assert not ok and "+2.0" in why and "chrony" in why


def test_clock_within_the_limit_is_fine(links: list[MavlinkLink | Peer], port: int) -> None:
    link, _ = pair(links, port)
    flight = Flight(config(), 0, link)
    wait_until(lambda: link.clock_offset_s is not None, 8, "SYSTEM_TIME")
    assert flight.clock_ok()[0]


def test_frames_the_agent_never_reads_are_skipped_unless_a_block_waits_for_them(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    """PX4 streams ATTITUDE to an onboard link: counted and not decoded, telemetry intact."""
    link, peer = pair(links, port)
    wait_until(lambda: link.telemetry.heartbeat_t > 0, 5.0, "a heartbeat")
    attitude = mav.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)
    before = link.stats["skipped"]
    for _ in range(5):
        peer.send(attitude)
    wait_until(lambda: link.stats["skipped"] >= before + 5, 5.0, "5 frames skipped")
    with link.messages("ATTITUDE", "HEARTBEAT") as inbox:
        peer.send(attitude)
        kinds = set()
        deadline = time.monotonic() + 5.0
        while "ATTITUDE" not in kinds and time.monotonic() < deadline:
            kinds.add(inbox.get(timeout=5.0).get_type())
    assert "ATTITUDE" in kinds
    assert link.stats["malformed"] == 0 and link.telemetry.heartbeat_t > 0


def test_a_late_reader_is_not_the_autopilots_silence_up_to_the_grace(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    """An overloaded process that runs its reader late: the reports wait in the socket, so
    that lateness is not a lost link (up to READER_GRACE_S); a silent autopilot is one."""
    link, peer = pair(links, port)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is None
    wait_until(lambda: link.telemetry.position_t > 0, 5, "a position report")
    hold, held = threading.Event(), threading.Event()

    def stall(msg: object, _t: float) -> None:  # the reader, kept from its next look
        if hold.is_set() and getattr(msg, "get_type", lambda: "")() == "GLOBAL_POSITION_INT":
            held.set()
            time.sleep(1.0 + READER_GRACE_S)
            hold.clear()

    link.add_listener(stall)
    hold.set()
    wait_until(held.is_set, 5, "the reader held up")
    t0 = time.monotonic()
    worst = 0.0
    while time.monotonic() - t0 < 0.9:  # positions keep arriving, unread
        worst = max(worst, link.position_silence())
        time.sleep(0.01)
    assert worst < 0.5, f"a late reader looked like {worst:.2f} s of silence"
    wait_until(lambda: link.position_silence() > 0.5, 2.0, "silence past the grace")
    assert link.stats["reader_late"] == 0  # (counted when it is back)
    wait_until(lambda: not hold.is_set(), 3, "the reader back")
    wait_until(lambda: link.position_silence() < 0.2, 2, "fresh reports")
    assert link.stats["reader_late"] >= 1
    peer.silent = True  # the autopilot itself falls silent: the reader looks on time
    t_off = time.monotonic()
    wait_until(lambda: link.position_silence() > 0.5, 2, "the silence seen")
    assert time.monotonic() - t_off < 0.5 + 0.3


def test_a_late_pumps_backlog_is_not_silence_while_it_is_decoded(
    links: list[MavlinkLink | Peer], port: int
) -> None:
    """The pump held up 0.8 s (a late pass, as in a hosting process at K = 50): the reports
    wait in the socket. While its next look decodes that backlog, the time it waited is
    unknown, not silence; a look that has only begun does not reset the grace."""
    link, _peer = pair(links, port)
    flight = Flight(config(), 0, link)
    flight.connect()
    assert flight.failed is None
    wait_until(lambda: link.telemetry.position_t > 0, 5, "a position report")
    seen: list[float] = []
    stall = threading.Event()

    def held() -> None:  # a job on the same pump: its pass runs 0.8 s late
        if stall.is_set():
            stall.clear()
            time.sleep(0.8)

    def during(msg: object, _t: float) -> None:  # every report of the backlog, as decoded
        seen.append(link.position_silence())

    job = link.pump.every(0.05, held, "a slow job")
    link.add_listener(during)
    try:
        time.sleep(0.3)
        seen.clear()
        stall.set()
        wait_until(lambda: not stall.is_set(), 2, "the stall begun")
        wait_until(lambda: link.stats["reader_late"] >= 1, 3, "the late pass")
        time.sleep(0.3)
        assert len(seen) >= 5, "the backlog was decoded"
        assert max(seen) < 0.5, f"a backlog looked like {max(seen):.2f} s of silence"
    finally:
        link.pump.cancel(job)

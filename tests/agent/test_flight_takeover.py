"""The flight layer against the strict mock autopilot (``sitl_mock.Fleet``), both flavours.

Start-up before the fix (progress lines, then formation); an operator's mode
change is a take-over, asserted from the mock's record of what the vehicle
received; a bad leg value holds; a reboot mid-flight is noticed, the streams
are asked for again and the vehicle is left cleanly; the serial (pty), TCP
and signed links.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import SwarmConfig, load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from agent.protocol import Leg
from gcs.local import free_port_base
from planner.ulmc import Profile
from sitl_mock import Fleet, FleetConfig, SigningConfig

from .link_peer import wait_until
from .swarm_proc import fast_vertical

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(120)]

KEY = bytes(range(32))


def config() -> SwarmConfig:
    return load(
        "config/demo.toml",
        ["swarm.altitude_m=6.0", "mavlink.startup_timeout_s=40", "mavlink.progress_s=1"],
    )


def fleet_config(flavour: str, **kw: object) -> FleetConfig:
    return FleetConfig(
        count=1, flavour=flavour, base_port=free_port_base(1), positions=((0.0, 0.0),), **kw
    )  # type: ignore[arg-type]


def ours(fleet: Fleet, since_wall_s: float) -> list[str]:
    """What the vehicle received from the agent (component 191) other than heartbeats/params."""
    return [
        e.msg_type
        for e in fleet.received(0, since_wall_s)
        if e.compid == 191
        and (e.is_command or e.is_setpoint or e.is_mode_change or e.msg_type == "SET_MODE")
    ]


def fly(flavour: str, ekf_delay_s: float) -> Iterator[tuple[Fleet, Flight]]:
    """A mock vehicle of ``flavour`` and a Flight started on it, in formation."""
    # the climb to 6 m and the landing are not what these tests are about: 8 m/s up, 2 m/s down
    fc = fleet_config(flavour, ekf_delay_s=ekf_delay_s, params=fast_vertical(flavour))
    with Fleet(fc) as fleet:
        link = MavlinkLink(f"udpin://127.0.0.1:{fc.base_port}", 1)
        flight = Flight(config(), 0, link)
        try:
            flight.startup(timeout_s=60)
            assert flight.ready.is_set(), flight.failed
            yield fleet, flight
        finally:
            flight.close()
            link.close()


@pytest.fixture(params=["ardupilot", "px4"])
def flying(request: pytest.FixtureRequest) -> Iterator[tuple[Fleet, Flight]]:
    """Started 3 s before the fix: the agent waits it out, then flies to its formation."""
    yield from fly(request.param, 3.0)


@pytest.fixture(params=["ardupilot", "px4"])
def flying_soon(request: pytest.FixtureRequest) -> Iterator[tuple[Fleet, Flight]]:
    """Started with the fix 0.5 s away, for tests about what happens in flight."""
    yield from fly(request.param, 0.5)


def operator(fleet: Fleet, custom_mode: int) -> None:
    """A ground station on the vehicle's own port switches it to ``custom_mode``."""
    gcs = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{fleet.vehicle_port(0)}", source_system=255, source_component=190
    )
    fl = fleet.config.flavour
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    p2, p3 = (main, sub) if fl == "px4" else (custom_mode, 0)
    try:
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, p2, p3, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None and ack.command == mav.MAV_CMD_DO_SET_MODE:
                assert ack.result == mav.MAV_RESULT_ACCEPTED
                return
        raise AssertionError("the operator's mode change was not acknowledged")
    finally:
        gcs.close()


def test_startup_before_the_fix_then_a_take_over_by_the_operator(
    flying: tuple[Fleet, Flight], caplog: pytest.LogCaptureFixture
) -> None:
    fleet, flight = flying
    assert ours(fleet, time.time() - 1.0), "setpoints were streaming"
    assert flight.taken_over() is None
    pilot = {"ardupilot": 5, "px4": (3 << 16)}[fleet.config.flavour]  # LOITER / POSCTL
    operator(fleet, pilot)
    wait_until(lambda: flight.taken_over() is not None, 3, "take-over noticed")
    assert flight.taken_over() == "operator"
    noticed = time.time()
    flight.release()
    flight.return_home()  # what a leave asks for: refused, the vehicle is the operator's
    flight.hold()
    time.sleep(2.0)
    assert ours(fleet, noticed + 0.1) == [], "no command, mode change or setpoint after it"
    assert fleet.state(0).custom_mode == pilot, "the agent never switched the mode back"
    beats = [e for e in fleet.received(0, noticed) if e.compid == 191 and e.msg_type == "HEARTBEAT"]
    assert beats, "still a polite companion"


def test_the_setpoint_stream_survives_a_bad_leg(flying_soon: tuple[Fleet, Flight]) -> None:
    fleet, flight = flying_soon
    here = flight.local()
    assert here is not None
    flight.fly(Leg(here, (math.nan, 0.0), Profile(flight.clock(), 10.0, 2.0, 1.0)))
    t0 = time.time()
    time.sleep(1.0)
    assert flight.stream_alive
    assert flight.leg is None and flight.hold_at is not None, "it holds where it was"
    assert ours(fleet, t0 + 0.3).count("SET_POSITION_TARGET_GLOBAL_INT") >= 10
    assert flight.taken_over() is None


def test_a_reboot_in_flight_is_noticed_and_the_vehicle_left(
    flying_soon: tuple[Fleet, Flight],
) -> None:
    fleet, flight = flying_soon
    link = flight.link
    assert link.streams is not None
    restarts = link.streams.restarts
    t0 = time.time()
    fleet.reboot(0)
    wait_until(lambda: flight.taken_over() is not None, 10, "the vehicle is no longer ours")
    assert flight.taken_over() == "autopilot"
    wait_until(lambda: link.streams is not None and link.streams.restarts > restarts, 15, "re-ask")
    wait_until(
        lambda: any(
            e.compid == 191 and e.msg_type == "REQUEST_DATA_STREAM" for e in fleet.received(0, t0)
        ),
        15,
        "streams asked for again (by message: the vehicle is no longer ours)",
    )
    wait_until(lambda: link.telemetry.position_t > time.monotonic() - 1, 20, "telemetry back")
    assert ours(fleet, time.time() - 1.0) == [], "streams by REQUEST_DATA_STREAM, no command"


def test_startup_progress_lines_before_the_fix(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    fc = fleet_config("ardupilot", ekf_delay_s=4.0)
    with Fleet(fc):
        link = MavlinkLink(f"udpin://127.0.0.1:{fc.base_port}", 1)
        flight = Flight(config(), 0, link)
        try:
            flight.connect()
            assert flight.failed is None, flight.failed
            lines = [r.getMessage() for r in caplog.records]
            assert any("waiting for GPS fix / EKF" in m for m in lines), lines
            assert link.telemetry.has_fix
        finally:
            link.close()


@pytest.mark.parametrize("kind", ["pty", "tcp", "signed"])
def test_serial_tcp_and_signed_links_to_the_mock(kind: str) -> None:
    extra: dict[str, object] = {"ekf_delay_s": 0.5}
    if kind == "pty":
        extra["pty"] = True
    elif kind == "tcp":
        extra["tcp_base_port"] = free_port_base(1, kind=__import__("socket").SOCK_STREAM)
    else:
        extra["signing"] = SigningConfig(KEY)
    fc = fleet_config("ardupilot", **extra)
    with Fleet(fc) as fleet:
        if kind == "pty":
            url = f"serial://{fleet.pty_path(0)}:115200"
        elif kind == "tcp":
            url = f"tcp://127.0.0.1:{fleet.tcp_port(0)}"
        else:
            url = f"udpin://127.0.0.1:{fc.base_port}"
        link = MavlinkLink(url, 1, signing_key=KEY if kind == "signed" else None)
        try:
            flight = Flight(config(), 0, link)
            flight.connect()
            assert flight.failed is None, flight.failed
            link.command(mav.MAV_CMD_DO_SET_MODE, (1, 4))
            assert fleet.state(0).custom_mode == 4
            assert link.stats["unsigned"] == link.stats["bad_signature"] == 0
            if kind == "signed":
                assert not fleet.stats(0).get("unsigned"), "everything the agent sent was signed"
        finally:
            link.close()

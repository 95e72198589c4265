"""pymavlink ground stations fly the mock over real UDP: both flavours, signing, missions."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import Fleet, FleetConfig, SigningConfig
from sitl_mock.geo import geo_from_ned

from .helpers import Client, free_port_base, wait_until

pytestmark = pytest.mark.live

ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3
KEY = bytes.fromhex("0f" * 32)


def _takeoff(c: Client, flavour: str, alt: float) -> None:
    if flavour == "ardupilot":
        c.guided()
        c.arm()
        assert c.command(22, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
    else:
        c.drain()
        c.mav.param_set_send(c.target, 1, b"MIS_TAKEOFF_ALT", alt, mavlink.MAV_PARAM_TYPE_REAL32)
        echo = c.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert echo.param_value == pytest.approx(alt)
        c.arm()
        assert c.command(22, *[math.nan] * 7) == ACCEPTED
    c.wait("GLOBAL_POSITION_INT", lambda m: m.relative_alt > (alt - 0.3) * 1000, timeout_s=20)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_pymavlink_flies_both_flavours(flavour: str) -> None:
    base = free_port_base(1)
    params = (("COM_OF_LOSS_T", 5.0),) if flavour == "px4" else (("LAND_SPEED", 150.0),)
    cfg = FleetConfig(
        count=1, flavour=flavour, base_port=base, ekf_delay_s=3.0, speedup=6.0, params=params
    )
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            assert c.command(22, 0, 0, 0, 0, 0, 0, 10) == DENIED  # disarmed
            _takeoff(c, flavour, 8.0)
            home = fleet.state(0).home
            # DO_REPOSITION as COMMAND_INT with the change-mode flag, AMSL altitude
            lat, lon, alt = geo_from_ned(home, 40.0, 0.0, -8.0)
            result = c.command_int(
                192,
                mavlink.MAV_FRAME_GLOBAL,
                (-1, 1, 0, math.nan),
                int(lat * 1e7),
                int(lon * 1e7),
                alt,
            )
            assert result == ACCEPTED
            assert c.command(178, 1, 4.0, -1, 0) == ACCEPTED
            assert c.command(178, 1, 500.0, -1, 0) == DENIED
            assert c.command(178, 1, -2.0, -1, 0) == DENIED
            wait_until(lambda: fleet.state(0).north_m > 39.0, 30)
            assert fleet.state(0).speed_limit_m_s == pytest.approx(4.0)
            # stream position + velocity targets in the setpoint mode
            setpoint_mode = (1, 4) if flavour == "ardupilot" else (1, 6)
            lat2, lon2, _ = geo_from_ned(home, 40.0, 20.0, 0.0)

            def target() -> None:
                c.mav.set_position_target_global_int_send(
                    0,
                    c.target,
                    1,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    0b110111000000,
                    int(lat2 * 1e7),
                    int(lon2 * 1e7),
                    10.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )

            target()
            assert c.command(176, *setpoint_mode) == ACCEPTED
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and fleet.state(0).east_m < 19.5:
                target()
                time.sleep(0.05)
            s = fleet.state(0)
            assert (s.north_m, s.east_m, -s.down_m) == pytest.approx((40, 20, 10), abs=0.6)
            assert c.command(21) == ACCEPTED
            c.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout_s=40)
            assert c.wait("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_signed_client_flies_and_unsigned_client_is_refused() -> None:
    base = free_port_base(2)
    cfg = FleetConfig(
        count=2,
        flavour="ardupilot",
        base_port=base,
        ekf_delay_s=0.5,
        speedup=4.0,
        signing=SigningConfig(KEY),
    )
    with Fleet(cfg) as fleet:
        signed = Client(base, key=KEY)
        unsigned = Client(base + 1, request_streams=False)  # its requests would be dropped
        try:
            hb = unsigned.wait("HEARTBEAT")  # telemetry is signed but readable
            assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED
            _takeoff(signed, "ardupilot", 5.0)
            assert fleet.state(0).armed
            unsigned.mav.command_long_send(2, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0)
            unsigned.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            with pytest.raises(AssertionError):
                unsigned.wait("COMMAND_ACK", timeout_s=1.5)
            assert not fleet.state(1).armed
            assert fleet.stats(1)["unsigned"] >= 2
        finally:
            signed.close()
            unsigned.close()


@pytest.mark.timeout(60)
def test_observer_port_receives_telemetry_read_only() -> None:
    base = free_port_base(2)
    observer_base = free_port_base(2)
    cfg = FleetConfig(
        count=2, base_port=base, observer_base_port=observer_base, ekf_delay_s=0.0, speedup=2.0
    )
    with Fleet(cfg):
        observer = Client(observer_base + 1, request_streams=False)  # a tap, no ground station
        try:
            gpi = observer.wait("GLOBAL_POSITION_INT")
            assert gpi.get_srcSystem() == 2
            kinds = set()
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                m = observer.conn.recv_match(blocking=True, timeout=0.2)
                if m is not None:
                    kinds.add(m.get_type())
            assert kinds == {"GLOBAL_POSITION_INT", "HEARTBEAT"}  # ground truth, nothing else
        finally:
            observer.close()


@pytest.mark.timeout(90)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_mission_upload_and_auto_flight(flavour: str) -> None:
    base = free_port_base(1)
    rtl_alt = ("RTL_ALT", 1000.0) if flavour == "ardupilot" else ("RTL_RETURN_ALT", 10.0)
    cfg = FleetConfig(
        count=1, flavour=flavour, base_port=base, ekf_delay_s=0.0, speedup=8.0, params=(rtl_alt,)
    )
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            home = fleet.state(0).home
            items = [(16, 0, 0, 0)] if flavour == "ardupilot" else []  # ArduPilot's home slot
            items += [(22, 0, 0, 6), (16, 25, 0, 6), (16, 25, 25, 6), (20, 0, 0, 0)]
            c.drain()
            c.mav.mission_count_send(c.target, 1, len(items))
            while True:
                msg = c.wait(["MISSION_REQUEST_INT", "MISSION_ACK"])
                if msg.get_type() == "MISSION_ACK":
                    assert msg.type == mavlink.MAV_MISSION_ACCEPTED
                    break
                cmd, north, east, alt = items[msg.seq]
                lat, lon, _ = geo_from_ned(home, north, east, 0.0)
                x, y = (int(lat * 1e7), int(lon * 1e7)) if north or east else (0, 0)
                c.mav.mission_item_int_send(
                    c.target,
                    1,
                    msg.seq,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    cmd,
                    0,
                    1,
                    0,
                    0,
                    0,
                    math.nan,
                    x,
                    y,
                    alt,
                )
            c.arm()
            assert c.command(300) == ACCEPTED  # MISSION_START
            first = 1 if flavour == "ardupilot" else 0
            reached: list[int] = []
            deadline = time.monotonic() + 60
            while len(reached) < len(items) - first - 1 and time.monotonic() < deadline:
                msg = c.conn.recv_match(type="MISSION_ITEM_REACHED", blocking=True, timeout=0.5)
                if msg is not None and msg.seq not in reached:
                    reached.append(msg.seq)
            assert reached == list(range(first, len(items) - 1))
            c.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout_s=40)  # RTL landed
            s = fleet.state(0)
            assert math.hypot(s.north_m, s.east_m) < 1.5
        finally:
            c.close()


@pytest.mark.timeout(30)
def test_malformed_traffic_never_stops_the_vehicle() -> None:
    import socket

    base = free_port_base(1)
    with Fleet(FleetConfig(count=1, base_port=base, ekf_delay_s=0.0)) as fleet:
        c = Client(base)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                for junk in (
                    b"",
                    b"\xfd",
                    b"\xfd\xff\x00" + bytes(300),
                    bytes(range(256)),
                    b"\xfe\x05" + bytes(20),
                ):
                    raw.sendto(junk, ("127.0.0.1", fleet.vehicle_port(0)))
            c.mav.command_long_send(c.target, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0)
            assert c.wait("COMMAND_ACK").result == DENIED
            assert c.command(31337) == UNSUPPORTED
            assert c.command(400, 1) == ACCEPTED
            assert fleet.stats(0)["malformed"] >= 3
        finally:
            c.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_streamed_line_with_feed_forward_is_tracked_closely(flavour: str) -> None:
    """The agent's pattern: GLOBAL_INT position + velocity along a line at 10 Hz."""
    base = free_port_base(1)
    cfg = FleetConfig(
        count=1,
        flavour=flavour,
        base_port=base,
        ekf_delay_s=0.0,
        speedup=2.0,
        params=(("COM_OF_LOSS_T", 5.0),) if flavour == "px4" else (),
    )
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            _takeoff(c, flavour, 6.0)
            wait_until(lambda: fleet.state(0).landed_state == 2, 10)  # IN_AIR
            start = fleet.state(0)
            home = start.home

            def reference(t: float) -> tuple[float, float]:
                """East offset and speed: 1 m/s² up to 5 m/s, then constant."""
                t = max(t, 0.0)
                return (0.5 * t * t, t) if t < 5.0 else (12.5 + 5.0 * (t - 5.0), 5.0)

            def send(t: float) -> None:
                east, speed = reference(t)
                lat, lon, _ = geo_from_ned(home, start.north_m, start.east_m + east, 0.0)
                c.mav.set_position_target_global_int_send(
                    0,
                    c.target,
                    1,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    0b110111000000,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    6.0,
                    0.0,
                    speed,
                    0.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )

            t0 = fleet.sim_time() + 1.0
            send(0.0)
            mode = (1, 4) if flavour == "ardupilot" else (1, 6)
            assert c.command(176, *mode) == ACCEPTED
            errors = []
            while fleet.sim_time() - t0 < 9.0:
                send(fleet.sim_time() - t0)
                s = fleet.state(0)
                if s.time_s - t0 > 2.0:
                    errors.append(abs(s.east_m - start.east_m - reference(s.time_s - t0)[0]))
                time.sleep(0.1)
            mean = sum(errors) / len(errors)
            assert len(errors) > 20
            assert mean < 0.6 and max(errors) < 1.5, (mean, max(errors))  # seen: 0.2/0.3, 0.5/0.6
        finally:
            c.close()

"""pymavlink clients against the strict mock over real UDP, TCP and a pty.

Silence until asked, reboot, serving on TCP and a pseudo-terminal, MAVLink
signing as the firmware enforces it (SETUP_SIGNING, unsigned and wrong-key
frames dropped silently), and the record of what each vehicle received.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import Fleet, FleetConfig, control_request
from sitl_mock.config import load_toml

from .helpers import Client, free_port_base, wait_until

pytestmark = pytest.mark.live

ACCEPTED = 0
KEY = bytes(range(32))


def _count(c: Client, seconds: float) -> Counter[str]:
    """Message types received over ``seconds`` of wall time."""
    out: Counter[str] = Counter()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = c.conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            out[msg.get_type()] += 1
    return out


@pytest.mark.timeout(60)
def test_silence_until_asked_then_the_asked_rates_arrive() -> None:
    base = free_port_base(1)
    cfg = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.0, speedup=2.0)
    with Fleet(cfg):
        c = Client(base, request_streams=False)
        try:
            quiet = _count(c, 2.0)
            assert set(quiet) <= {"HEARTBEAT", "TIMESYNC"} and quiet["HEARTBEAT"] >= 3
            c.mav.request_data_stream_send(c.target, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
            assert c.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 200_000) == ACCEPTED  # 5 Hz
            c.wait("GLOBAL_POSITION_INT")
            asked = _count(c, 2.0)  # 4 sim seconds at speed-up 2: about 20 of each
            assert 15 <= asked["GLOBAL_POSITION_INT"] <= 24
            assert 15 <= asked["LOCAL_POSITION_NED"] <= 24
            assert 15 <= asked["ATTITUDE"] <= 24
            assert "SYS_STATUS" not in asked and "GPS_RAW_INT" not in asked
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_reboot_forgets_stream_requests_and_restarts_boot_time() -> None:
    base, control = free_port_base(1), free_port_base(1)
    cfg = FleetConfig(
        count=1, flavour="ardupilot", base_port=base, ekf_delay_s=8.0, speedup=4.0,
        control_port=control, reboot_s=6.0,  # 1.5 s of wall-clock silence to observe
    )
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            c.wait_fix()
            c.drain()  # booted past the EKF's 8 s: the reboot must bring the time back under
            c.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 8000, timeout_s=5)
            assert c.command(246, 1) == ACCEPTED  # PREFLIGHT_REBOOT_SHUTDOWN
            wait_until(lambda: not fleet.booted(0), 2)
            c.drain()
            assert _count(c, 0.5) == Counter()  # silent while rebooting
            hb = c.wait("HEARTBEAT", timeout_s=5)
            assert fleet.booted(0) and hb.custom_mode == 0
            after = _count(c, 0.8)
            assert "GLOBAL_POSITION_INT" not in after and after["HEARTBEAT"] >= 2
            c.request_streams()
            c.drain()
            gpi = c.wait("GLOBAL_POSITION_INT")
            assert gpi.time_boot_ms < 8000 and gpi.lat == 0  # boot time restarted, no fix yet
            c.wait_fix()
            # the test hook does the same through the control port
            assert control_request(control, {"op": "reboot", "vehicle": 0})["ok"]
            wait_until(lambda: fleet.booted(0), 5)
            assert "GLOBAL_POSITION_INT" not in _count(c, 1.0)
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_a_new_mav_sysid_takes_effect_at_the_reboot() -> None:
    base = free_port_base(1)
    cfg = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.0,
                      speedup=4.0, reboot_s=1.0)
    with Fleet(cfg) as fleet:
        c = Client(base, request_streams=False)
        try:
            c.mav.param_request_read_send(1, 1, b"MAV_SYSID", -1)
            assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_SYSID").param_value == 1
            c.mav.param_set_send(1, 1, b"MAV_SYSID", 7, mavlink.MAV_PARAM_TYPE_INT32)
            assert c.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_SYSID").param_value == 7
            assert c.wait("HEARTBEAT").get_srcSystem() == 1  # not before a reboot
            assert c.command(246, 1) == ACCEPTED
            hb = c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 7, timeout_s=5)
            assert hb is not None and fleet.sysid(0) == 7
            c.target = 7
            assert c.command(176, 1, 5) == ACCEPTED  # it answers to its new id
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_reboot_is_refused_in_flight() -> None:
    base = free_port_base(1)
    cfg = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.5, speedup=4.0)
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            c.guided()
            c.arm()
            assert c.command(246, 1) == mavlink.MAV_RESULT_FAILED
            assert fleet.booted(0) and fleet.state(0).armed
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_watchdog_reboot_in_flight_holds_and_forgets_the_streams() -> None:
    base, control = free_port_base(1), free_port_base(1)
    cfg = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.5, speedup=4.0,
                      control_port=control, reboot_s=4.0)
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            c.guided()
            c.arm()
            assert c.command(22, 0, 0, 0, 0, 0, 0, 6) == ACCEPTED
            # settled at the 6 m take-off altitude (the hold through the reboot is checked
            # there), and up for longer than the reboot (4 s) and the silences observed below
            # (1.4 s of wall time, 5.6 s simulated) take, so a restarted boot time shows
            c.wait(
                "GLOBAL_POSITION_INT",
                lambda m: abs(m.relative_alt - 6000) < 300
                and abs(m.vz) < 20
                and m.time_boot_ms > 15_000,
                timeout_s=20,
            )
            c.drain()
            before_ms = c.wait("GLOBAL_POSITION_INT").time_boot_ms
            t_reboot = fleet.sim_time()
            assert control_request(control, {"op": "reboot", "vehicle": 0})["ok"]
            assert not fleet.booted(0)
            c.drain()
            assert _count(c, 0.6) == Counter()  # silent, but still flying
            s = fleet.state(0)
            assert s.armed and s.down_m < -5.0
            hb = c.wait("HEARTBEAT", timeout_s=5)
            assert hb.custom_mode == 0 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert "GLOBAL_POSITION_INT" not in _count(c, 0.8)  # requests forgotten
            c.request_streams()
            c.drain()
            gpi = c.wait("GLOBAL_POSITION_INT")
            since_s = fleet.sim_time() - t_reboot
            assert gpi.time_boot_ms <= since_s * 1000 < before_ms  # boot time restarted
            assert gpi.relative_alt > 5000
            assert fleet.state(0).down_m == pytest.approx(-6.0, abs=0.5)  # held
        finally:
            c.close()


@pytest.mark.timeout(30)
def test_system_time_is_gps_time_with_a_settable_offset() -> None:
    base, control = free_port_base(2), free_port_base(1)
    cfg = FleetConfig(count=2, flavour="px4", base_port=base, ekf_delay_s=0.0,
                      control_port=control, clock_offset_s=-1.0)
    with Fleet(cfg):
        c0, c1 = Client(base), Client(base + 1)
        try:
            assert control_request(control, {"op": "clock", "vehicle": 1, "offset_s": 30.0})["ok"]
            bad = control_request(control, {"op": "clock", "vehicle": 1, "offset_s": "nan"})
            assert not bad["ok"]
            c0.drain()
            c1.drain()
            for c, offset in ((c0, -1.0), (c1, 30.0)):
                msg = c.wait("SYSTEM_TIME", lambda m: m.time_unix_usec > 0)
                assert msg.time_unix_usec / 1e6 - time.time() == pytest.approx(offset, abs=0.5)
        finally:
            c0.close()
            c1.close()


def test_heartbeat_type_is_configurable() -> None:
    base = free_port_base(1)
    with Fleet(FleetConfig(count=1, base_port=base, mav_type=1, ekf_delay_s=0.0)):
        c = Client(base, request_streams=False)
        try:
            assert c.wait("HEARTBEAT").type == mavlink.MAV_TYPE_FIXED_WING
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_tcp_serving_like_sitl() -> None:
    base, tcp = free_port_base(1), free_port_base(21, socket.SOCK_STREAM)
    cfg = FleetConfig(
        count=2, flavour="ardupilot", base_port=base, tcp_base_port=tcp, ekf_delay_s=0.0,
        speedup=2.0, mode_revert_s=0.0,
    )
    with Fleet(cfg) as fleet:
        assert fleet.tcp_port(1) == tcp + 10
        # like SITL, a vehicle waits for its first TCP client before it boots
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as quiet:
            quiet.bind(("127.0.0.1", base + 1))
            quiet.settimeout(1.0)
            with pytest.raises(TimeoutError):
                quiet.recvfrom(1024)
        assert not fleet.booted(0) and not fleet.booted(1)
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp + 10}", source_system=254)
        try:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb.get_srcSystem() == 2
            conn.mav.request_data_stream_send(2, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
            gpi = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
            assert gpi is not None
            conn.mav.command_long_send(2, 1, 176, 0, 1, 5, 0, 0, 0, 0, 0)  # LOITER
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.result == ACCEPTED
            wait_until(lambda: fleet.state(1).custom_mode == 5, 2)
            entry = [e for e in fleet.received(1) if e.command == 176][-1]
            assert entry.link == "tcp" and entry.sysid == 254 and entry.mode == 5
            assert fleet.booted(1) and not fleet.booted(0)
        finally:
            conn.close()
        # the UDP link was not asked for anything: only heartbeats there
        c = Client(base + 1, request_streams=False)
        try:
            assert set(_count(c, 1.0)) <= {"HEARTBEAT", "TIMESYNC"}
        finally:
            c.close()


class PtyClient:
    """A serial client on the slave side of the mock's pty (no pyserial needed)."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.mav = mavlink.MAVLink(None, 253, 190)
        self.mav.robust_parsing = True

    def send(self, msg: mavlink.MAVLink_message) -> None:
        os.write(self.fd, msg.pack(self.mav))

    def wait(self, msg_type: str, timeout_s: float = 5.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.fd], [], [], 0.1)
            if not ready:
                continue
            for msg in self.mav.parse_buffer(os.read(self.fd, 4096)) or []:
                if msg.get_type() == msg_type:
                    return msg
        raise AssertionError(f"no {msg_type} on the pty within {timeout_s} s")

    def close(self) -> None:
        os.close(self.fd)


@pytest.mark.timeout(60)
def test_pty_serving_the_serial_path(tmp_path: Path) -> None:
    base = free_port_base(1)
    cfg = FleetConfig(
        count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.0, speedup=2.0,
        pty_dir=str(tmp_path / "ptys"),
    )
    with Fleet(cfg) as fleet:
        path = fleet.pty_path(0)
        assert path is not None and path.startswith("/dev/pts/")
        link = tmp_path / "ptys" / "vehicle0"
        assert os.path.realpath(link) == path
        client = PtyClient(str(link))
        try:
            assert client.wait("HEARTBEAT").get_srcSystem() == 1
            client.send(mavlink.MAVLink_request_data_stream_message(1, 1, 10, 5, 1))  # EXTRA1
            assert client.wait("ATTITUDE") is not None
            client.send(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 5, 0, 0, 0, 0, 0))
            assert client.wait("COMMAND_ACK").result == ACCEPTED
            assert [e.link for e in fleet.received(0) if e.command == 176] == ["pty"]
        finally:
            client.close()
    assert not link.exists()


@pytest.mark.timeout(60)
def test_signing_provisioned_by_setup_signing_then_enforced() -> None:
    base = free_port_base(1)
    cfg = FleetConfig(count=1, flavour="ardupilot", base_port=base, ekf_delay_s=0.0, speedup=2.0)
    with Fleet(cfg) as fleet:
        owner = Client(base)
        # strangers on loopback, talking straight to the vehicle's port (it answers them)
        stranger = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{fleet.vehicle_port(0)}", source_system=66
        )
        wrong = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{fleet.vehicle_port(0)}", source_system=77
        )
        try:
            stamp = int((time.time() - 1_420_070_400) * 100_000)
            hb = owner.wait("HEARTBEAT")
            assert not hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED
            owner.mav.setup_signing_send(1, 1, list(KEY), stamp)  # no ACK: the firmware sends none
            owner.conn.setup_signing(KEY, sign_outgoing=True)
            # from now on it signs what it sends
            owner.wait("HEARTBEAT", lambda m: m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED)
            owner.guided()
            owner.arm()
            assert owner.command(22, 0, 0, 0, 0, 0, 0, 5) == ACCEPTED
            wait_until(lambda: fleet.state(0).down_m < -1.0, 10)
            before = fleet.stats(0)
            for conn in (stranger, wrong):
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # lets the vehicle hear of it
                if conn is wrong:
                    conn.mav = conn.mav.__class__(conn, 77, 190)  # a MAVLink 2 codec
                    conn.setup_signing(bytes([9] * 32), sign_outgoing=True)
                # an unsigned (or wrongly signed) force-disarm in flight
                conn.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            # nor can a stranger replace the key
            stranger.mav.setup_signing_send(1, 1, [0] * 32, 0)
            # dropped silently: no NACK (the wrong-key client cannot even read the vehicle)
            assert stranger.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
            assert fleet.state(0).armed and fleet.state(0).down_m < -1.0
            after = fleet.stats(0)
            assert after["unsigned"] >= before.get("unsigned", 0) + 2
            assert after["bad_signature"] >= before.get("bad_signature", 0) + 1
            strangers = [e for e in fleet.received(0) if e.sysid in (66, 77)]
            assert {e.msg_type for e in strangers} <= {"HEARTBEAT"}
            assert owner.command(21) == ACCEPTED  # the owner still commands it (LAND)
        finally:
            owner.close()
            stranger.close()
            wrong.close()


@pytest.mark.timeout(60)
def test_received_record_through_the_control_port() -> None:
    base, control = free_port_base(1), free_port_base(1)
    cfg = FleetConfig(count=1, flavour="px4", base_port=base, ekf_delay_s=0.0, speedup=2.0,
                      control_port=control)
    with Fleet(cfg):
        c = Client(base)
        try:
            t0 = time.time()
            assert c.command(176, 1, 4, 3) == ACCEPTED  # HOLD
            for _ in range(5):
                c.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b110111111000, 0, 0, -5,
                                                         0, 0, 0, 0, 0, 0, 0, 0)
            port = c.conn.port.getsockname()[1]
            answer = wait_until(
                lambda: (a := control_request(
                    control, {"op": "received", "vehicle": 0, "since_wall_s": t0}
                ))["counts"] and a, 3,
            )
            counts = {(row[1], row[2], row[4]): row[5] for row in answer["counts"]}
            assert counts[(f"127.0.0.1:{port}", 255, "SET_POSITION_TARGET_LOCAL_NED")] == 5
            (entry,) = answer["entries"]
            assert (entry["command"], entry["mode"], entry["sysid"]) == (176, 4, 255)
            assert answer["complete"]
            later = control_request(
                control, {"op": "received", "vehicle": 0, "since_wall_s": time.time() + 1}
            )
            assert later["entries"] == [] and later["counts"] == []
        finally:
            c.close()


def test_toml_selects_lenient_tcp_pty_and_clock_offset(tmp_path: Path) -> None:
    path = tmp_path / "sitl.toml"
    path.write_text(
        "lenient = true\ntcp_base_port = 5760\npty = true\nclock_offset_s = -2.5\n"
        "mode_revert_s = 1.5\n"
    )
    kwargs = load_toml(path)
    cfg = FleetConfig(**kwargs)
    assert cfg.lenient and cfg.tcp_base_port == 5760 and cfg.serves_pty
    assert (cfg.clock_offset_s, cfg.mode_revert_s) == (-2.5, 1.5)
    assert FleetConfig().ekf_delay_s == 40.0 and not FleetConfig().lenient
    path.write_text('lenient = "yes"\n')
    with pytest.raises(ValueError, match="lenient"):
        load_toml(path)

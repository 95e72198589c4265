"""Whole fleets over UDP: ten vehicles at once, fault injection, config, the CLI."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_mock import Fault, Fleet, FleetConfig, Mode, control_request, load_toml
from sitl_mock.geo import geo_from_ned

from .helpers import Client, free_port_base, wait_until

pytestmark = pytest.mark.live

ACCEPTED = 0
REPO = Path(__file__).resolve().parents[2]


def _guided_takeoff(c: Client, alt: float) -> None:
    c.guided()
    c.arm()
    assert c.command(22, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED


@pytest.mark.timeout(90)
def test_ten_vehicles_reach_their_targets_within_acceleration_limits() -> None:
    n = 10
    base = free_port_base(n)
    cfg = FleetConfig(count=n, flavour="ardupilot", base_port=base, ekf_delay_s=1.0, speedup=4.0)
    with Fleet(cfg) as fleet:
        clients = [Client(base + i) for i in range(n)]
        try:
            assert [c.target for c in clients] == list(range(1, n + 1))
            for c in clients:
                _guided_takeoff(c, 5.0)
            wait_until(lambda: all(-fleet.state(i).down_m > 4.8 for i in range(n)), 30)
            targets = []
            for i, c in enumerate(clients):
                s = fleet.state(i)
                north, east = s.north_m + 10.0 + 5.0 * i, s.east_m - 3.0 * i
                lat, lon, alt = geo_from_ned(s.home, north, east, -5.0)
                assert (
                    c.command_int(192, 0, (-1, 0, 0, math.nan), int(lat * 1e7), int(lon * 1e7), alt)
                    == ACCEPTED
                )
                targets.append((north, east))
            samples: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]

            def arrived() -> bool:
                done = True
                for i, (north, east) in enumerate(targets):
                    s = fleet.state(i)
                    samples[i].append((s.time_s, s.vn_m_s, s.ve_m_s))
                    speed = math.hypot(s.vn_m_s, s.ve_m_s)
                    done &= math.hypot(s.north_m - north, s.east_m - east) < 0.3 and speed < 0.1
                return done

            wait_until(arrived, 45, period_s=0.02)
            for series in samples:
                speeds = [math.hypot(vn, ve) for _, vn, ve in series]
                assert max(speeds) <= 10.0 + 1e-6  # WPNAV_SPEED
                for (t0, vn0, ve0), (t1, vn1, ve1) in itertools.pairwise(series):
                    if t1 - t0 > 0.1:
                        assert math.hypot(vn1 - vn0, ve1 - ve0) / (t1 - t0) <= 2.5 * 1.05
        finally:
            for c in clients:
                c.close()


@pytest.mark.timeout(60)
def test_killed_vehicle_heartbeat_stops_others_continue() -> None:
    base = free_port_base(2)
    with Fleet(FleetConfig(count=2, base_port=base, ekf_delay_s=0.0, speedup=2.0)) as fleet:
        c0, c1 = Client(base), Client(base + 1)
        try:
            fleet.inject(0, Fault.KILL)
            # The mock sends synchronously, under the lock inject takes: once inject returns,
            # all it sent before is in our socket, and one drain discards it. The wait after
            # is the absence observed: 2 s of wall time, 4 heartbeats at speedup 2.
            c0.drain()
            with pytest.raises(AssertionError):
                c0.wait("HEARTBEAT", timeout_s=2.0)
            c1.wait("HEARTBEAT", timeout_s=2.0)
        finally:
            c0.close()
            c1.close()


@pytest.mark.timeout(60)
def test_link_loss_silences_the_vehicle_for_its_duration() -> None:
    """Nothing either way on the link; the ground-truth tap (observer) is no link and goes on."""
    base = free_port_base(2)
    cfg = FleetConfig(count=1, base_port=base, observer_base_port=base + 1, ekf_delay_s=0.0,
                      speedup=2.0)  # fmt: skip
    with Fleet(cfg) as fleet:
        c = Client(base)
        truth = Client(base + 1, request_streams=False)
        try:
            fleet.inject(0, "link-loss", duration_s=4.0)  # sim seconds: 2 s of wall time
            # (sent synchronously under the lock inject takes: one drain empties the socket;
            # the 1.2 s wait below, inside the 2 s gap, is the silence observed)
            c.drain()
            truth.drain()
            c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            with pytest.raises(AssertionError):
                c.wait(["HEARTBEAT", "COMMAND_ACK"], timeout_s=1.2)
            truth.wait("GLOBAL_POSITION_INT", timeout_s=0.5)  # still in the gap
            c.wait("HEARTBEAT", timeout_s=5.0)
            assert not fleet.state(0).armed  # the command was lost with the link
            assert fleet.stats(0)["link_down_drop"] >= 1
        finally:
            c.close()
            truth.close()


@pytest.mark.timeout(90)
def test_low_battery_triggers_rtl_and_lands_home() -> None:
    base = free_port_base(1)
    cfg = FleetConfig(
        count=1,
        flavour="ardupilot",
        base_port=base,
        ekf_delay_s=0.0,
        speedup=8.0,
        params=(("RTL_ALT", 1000.0), ("LAND_SPEED", 150.0)),
    )
    with Fleet(cfg) as fleet:
        c = Client(base)
        try:
            _guided_takeoff(c, 6.0)
            wait_until(lambda: -fleet.state(0).down_m > 5.8, 20)
            s = fleet.state(0)
            lat, lon, alt = geo_from_ned(s.home, 30.0, 20.0, -6.0)
            assert (
                c.command_int(192, 0, (-1, 0, 0, math.nan), int(lat * 1e7), int(lon * 1e7), alt)
                == ACCEPTED
            )
            wait_until(lambda: fleet.state(0).north_m > 29.0, 20)
            c.drain()
            fleet.inject(0, Fault.LOW_BATTERY)
            c.wait("STATUSTEXT", lambda m: "Battery" in m.text, timeout_s=5)
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 6, timeout_s=5)  # RTL
            sys_status = c.wait("SYS_STATUS")
            assert sys_status.battery_remaining <= 10
            c.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout_s=40)
            s = fleet.state(0)
            assert math.hypot(s.north_m, s.east_m) < 1.0 and s.mode is Mode.RTL
        finally:
            c.close()


@pytest.mark.timeout(60)
def test_gps_loss_and_motor_failure_show_in_telemetry() -> None:
    base = free_port_base(2)
    with Fleet(FleetConfig(count=2, base_port=base, ekf_delay_s=0.0, speedup=4.0)) as fleet:
        c0, c1 = Client(base), Client(base + 1)
        try:
            fleet.inject(0, Fault.GPS_LOSS)
            c0.wait("GPS_RAW_INT", lambda m: m.fix_type == 1 and m.satellites_visible == 0)
            assert c0.command(400, 1) == 1  # PX4: TEMPORARILY_REJECTED
            fleet.clear_faults(0)
            c0.wait("GPS_RAW_INT", lambda m: m.fix_type == 3)
            c1.arm()
            c1.drain()
            c1.mav.param_set_send(2, 1, b"MIS_TAKEOFF_ALT", 10.0, 9)
            c1.wait("PARAM_VALUE")
            assert c1.command(22, *[math.nan] * 7) == ACCEPTED
            wait_until(lambda: -fleet.state(1).down_m > 9.0, 20)
            c1.drain()
            fleet.inject(1, Fault.MOTOR_FAILURE)
            c1.wait("HEARTBEAT", lambda m: m.system_status == 6, timeout_s=5)  # EMERGENCY
            c1.wait("STATUSTEXT", lambda m: "Crash" in m.text, timeout_s=10)
            assert fleet.state(1).down_m == 0.0 and not fleet.state(1).armed
        finally:
            c0.close()
            c1.close()


def test_toml_config_positions_and_example_file(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(
        'flavour = "px4"\nspeedup = 2\n[params]\nMPC_XY_CRUISE = 7.5\n'
        "[[vehicle]]\nnorth_m = 1\neast_m = 2\n[[vehicle]]\nnorth_m = -3\neast_m = 4\n"
    )
    kwargs = load_toml(path)
    assert kwargs["count"] == 2 and kwargs["positions"] == ((1.0, 2.0), (-3.0, 4.0))
    base = free_port_base(2)
    with Fleet(FleetConfig(**kwargs, base_port=base)) as fleet:
        assert (fleet.state(1).north_m, fleet.state(1).east_m) == (0.0, 0.0)
        home = fleet.state(1).home
        lat, lon, _ = geo_from_ned(fleet.config.home, -3.0, 4.0, 0.0)
        assert (home.lat_deg, home.lon_deg) == pytest.approx((lat, lon))
        assert fleet.state(0).speed_limit_m_s == pytest.approx(7.5)
    example = load_toml(REPO / "config" / "sitl_example.toml")
    assert FleetConfig(**example).count == 3
    bad = tmp_path / "bad.toml"
    bad.write_text("colour = 3\n")
    with pytest.raises(ValueError, match="colour"):
        load_toml(bad)


def _tpmp(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )


@pytest.mark.timeout(60)
def test_cli_serves_a_fleet_and_injects_faults_from_outside() -> None:
    base = free_port_base(3)
    control = free_port_base(1)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tpmp",
            "sitl",
            "--count",
            "3",
            "--flavour",
            "ardupilot",
            "--base-port",
            str(base),
            "--control-port",
            str(control),
            "--speedup",
            "2",
            "--ekf-delay",
            "0",
            "--home=-35.36,149.16,584",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        c = Client(base + 2)
        try:
            assert c.target == 3
            hb = c.wait("HEARTBEAT")
            assert hb.autopilot == 3 and hb.get_srcComponent() == 1
            status = wait_until(lambda: _status(control), 10)
            assert [v["sysid"] for v in status["vehicles"]] == [1, 2, 3]
            assert status["vehicles"][0]["lat_deg"] == pytest.approx(-35.36)
            done = _tpmp("sitl", "fault", "--control-port", str(control), "--vehicle", "2", "kill")
            assert done.returncode == 0, done.stderr
            # answered in the mock's loop after the fault, which sends synchronously: what it
            # sent before is in our socket, one drain discards it; then 2 s (4 heartbeats at
            # speedup 2) of silence observed
            c.drain()
            with pytest.raises(AssertionError):
                c.wait("HEARTBEAT", timeout_s=2.0)
            c1 = Client(base + 1)
            try:
                done = _tpmp(
                    "sitl",
                    "fault",
                    "--control-port",
                    str(control),
                    "--vehicle",
                    "1",
                    "link-loss",
                    "--duration",
                    "1000",
                )
                assert done.returncode == 0, done.stderr
                c1.drain()  # (as above: the answer came after the fault; 1.5 s of silence)
                with pytest.raises(AssertionError):
                    c1.wait("HEARTBEAT", timeout_s=1.5)
                done = _tpmp("sitl", "clear", "--control-port", str(control), "--vehicle", "1")
                assert done.returncode == 0, done.stderr
                c1.wait("HEARTBEAT", timeout_s=3.0)
                # what vehicle 1 received (the client's stream requests), and a reboot
                done = _tpmp("sitl", "received", "--control-port", str(control), "--vehicle", "1")
                assert done.returncode == 0, done.stderr
                got = json.loads(done.stdout)
                assert {row[4] for row in got["counts"]} >= {"REQUEST_DATA_STREAM", "COMMAND_LONG"}
                assert [e["command"] for e in got["entries"]] == [511, 511]
                done = _tpmp("sitl", "reboot", "--control-port", str(control), "--vehicle", "1")
                assert done.returncode == 0, done.stderr
                assert json.loads(_tpmp("sitl", "status", "--control-port", str(control)).stdout)[
                    "vehicles"][1]["booted"] is False
            finally:
                c1.close()
            bad = control_request(control, {"op": "fault", "vehicle": 9, "fault": "kill"})
            assert bad["ok"] is False
            assert _tpmp("sitl", "status", "--control-port", str(control)).returncode == 0
        finally:
            c.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert proc.returncode == 0


def _status(port: int) -> dict[str, object] | None:
    try:
        return control_request(port, {"op": "status"}, timeout_s=0.5)
    except OSError:
        return None


@pytest.mark.timeout(30)
def test_acks_are_prompt_and_a_vehicle_bug_does_not_stop_the_fleet() -> None:
    base = free_port_base(2)
    with Fleet(FleetConfig(count=2, base_port=base, ekf_delay_s=0.0)) as fleet:
        c0, c1 = Client(base), Client(base + 1)
        try:
            latencies = []
            for _ in range(20):
                start = time.monotonic()
                c0.command(512, 242)  # REQUEST_MESSAGE(HOME_POSITION)
                latencies.append(time.monotonic() - start)
            assert max(latencies) < 0.5  # MAVSDK retries after ~0.5 s
            vehicle = fleet._slots[1].vehicle

            def broken() -> None:
                raise RuntimeError("injected bug")

            vehicle.land = broken  # type: ignore[method-assign,assignment]
            c1.mav.command_long_send(2, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
            wait_until(lambda: fleet.stats(1).get("internal_error", 0) >= 1, 5)
            assert c1.command(512, 242) == ACCEPTED  # vehicle 1 still answers
            c0.wait("HEARTBEAT")
        finally:
            c0.close()
            c1.close()


def test_fleet_api_params_and_sim_time() -> None:
    base = free_port_base(2)
    with Fleet(FleetConfig(count=2, base_port=base, speedup=5.0)) as fleet:
        assert fleet.count == 2 and fleet.port(1) == base + 1
        assert fleet.vehicle_port(0) != fleet.vehicle_port(1)
        assert fleet.set_param(1, "MPC_XY_CRUISE", 9.0)
        assert not fleet.set_param(1, "MPC_XY_CRUISE", math.nan)
        assert fleet.state(1).speed_limit_m_s == pytest.approx(9.0)
        assert fleet.state(0).speed_limit_m_s == pytest.approx(5.0)
        t0 = fleet.sim_time()
        time.sleep(0.2)
        assert fleet.sim_time() - t0 >= 0.9  # 5x faster than the wall clock
        wait_until(lambda: fleet.state(0).time_s > 0.5, 5)


@pytest.mark.timeout(30)
def test_vehicle_answers_whoever_talks_to_it() -> None:
    """A client may also send first (pymavlink udpout), from any port."""
    from pymavlink import mavutil

    base = free_port_base(1)
    with Fleet(FleetConfig(count=1, base_port=base, ekf_delay_s=0.0)) as fleet:
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{fleet.vehicle_port(0)}", source_system=254
        )
        try:
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            conn.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.result == ACCEPTED and ack.target_system == 254
            assert conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        finally:
            conn.close()


class FakeClock:
    """A clock the test advances by hand."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.timeout(30)
def test_runner_follows_an_injected_clock_and_speedup() -> None:
    clock = FakeClock()
    base = free_port_base(2)
    with Fleet(FleetConfig(count=2, base_port=base, speedup=3.0), clock=clock) as fleet:
        time.sleep(0.2)
        assert fleet.sim_time() == 0.0
        assert fleet.state(0).time_s == 0.0  # frozen clock: no simulated time passes
        clock.t += 2.0
        wait_until(lambda: fleet.state(1).time_s == pytest.approx(6.0), 5)
        assert fleet.sim_time() == pytest.approx(6.0)


@pytest.mark.timeout(30)
def test_a_late_runner_is_counted_and_reported() -> None:
    """The runner's process starved for 0.5 s (here: its clock jumps as a starved thread's
    does): every vehicle's telemetry waited, which the fleet counts, logs and reports."""
    jump = [0.0]
    base = free_port_base(2)
    cfg = FleetConfig(count=1, base_port=base, ekf_delay_s=0.0, control_port=base + 1)
    with Fleet(cfg, clock=lambda: time.monotonic() + jump[0]) as fleet:
        wait_until(lambda: fleet.state(0) is not None, 5.0)
        jump[0] = 0.5
        wait_until(lambda: fleet.worst_late_s >= 0.45, 5.0)
        assert fleet.late_ticks >= 1
        status = _status(base + 1)
        assert status is not None and status["late"] == {
            "ticks": fleet.late_ticks,
            "worst_s": round(fleet.worst_late_s, 3),
        }

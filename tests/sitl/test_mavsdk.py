"""MAVSDK (the native C++ core through the ``mavsdk`` 4.x binding) flies the mock."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest

from sitl_mock import Fleet, FleetConfig, Mode

from .helpers import free_port_base, wait_until

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action, ActionError  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.live


@pytest.fixture
def sdk() -> Iterator[Any]:
    instance = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    yield instance
    instance.destroy()


def _request_rates(telemetry: Telemetry) -> None:
    """Ask for the telemetry used: stock ArduCopter streams nothing unasked.

    MAVSDK turns each into a SET_MESSAGE_INTERVAL (PX4 streams them anyway).
    """
    telemetry.set_rate_position(10.0)
    telemetry.set_rate_gps_info(1.0)
    telemetry.set_rate_battery(1.0)
    telemetry.set_rate_landed_state(2.0)
    telemetry.set_rate_home(1.0)


def _arm(action: Action, timeout_s: float = 15.0) -> None:
    """Arm, retrying while the EKF is not ready: a real client must not give up."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            action.arm()
            return
        except ActionError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_mavsdk_flies_the_mock(flavour: str, sdk: Any) -> None:
    base = free_port_base(1)
    # A faster landing, and an offboard-loss timeout that tolerates a loaded machine at 5x.
    params = (
        (("LAND_SPEED", 150.0),)
        if flavour == "ardupilot"
        else (("MPC_LAND_SPEED", 2.0), ("COM_OF_LOSS_T", 3.0))
    )
    cfg = FleetConfig(
        count=1, flavour=flavour, base_port=base, ekf_delay_s=3.0, speedup=5.0, params=params
    )
    with Fleet(cfg) as fleet:
        sdk.add_any_connection(f"udpin://127.0.0.1:{base}")
        system = sdk.first_autopilot(10.0)
        assert system is not None
        action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)
        home = fleet.state(0).home
        _request_rates(telemetry)

        def known_position() -> Any:
            pos = telemetry.position()
            no_fix = pos.latitude_deg == 0.0 and pos.longitude_deg == 0.0  # ArduPilot, pre-fix
            return None if math.isnan(pos.latitude_deg) or no_fix else pos

        position = wait_until(known_position, 10)
        assert position.latitude_deg == pytest.approx(home.lat_deg, abs=1e-6)
        assert position.absolute_altitude_m == pytest.approx(home.alt_m, abs=0.1)

        _arm(action)
        action.set_takeoff_altitude(6.0)
        action.takeoff()
        wait_until(lambda: telemetry.position().relative_altitude_m > 5.7, 30)
        wait_until(lambda: telemetry.landed_state() == LandedState.IN_AIR, 10)

        # goto_location: DO_REPOSITION as COMMAND_INT, then the speed (in that order)
        p = telemetry.position()
        target_lat = p.latitude_deg + 30.0 / 111_195.0
        action.goto_location(target_lat, p.longitude_deg, p.absolute_altitude_m, 0.0)
        action.set_current_speed(4.0)
        wait_until(lambda: fleet.state(0).north_m > 29.0, 40)
        assert fleet.state(0).speed_limit_m_s == pytest.approx(4.0)
        assert max(abs(fleet.state(0).vn_m_s), 0.0) <= 4.05

        # offboard position control (OFFBOARD on PX4, GUIDED on ArduPilot)
        s = fleet.state(0)
        offboard.set_position_ned(PositionNedYaw(s.north_m, s.east_m + 10.0, -7.0, 0.0))
        offboard.start()
        expected = Mode.OFFBOARD if flavour == "px4" else Mode.GUIDED
        wait_until(lambda: fleet.state(0).mode is expected, 5)
        wait_until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 5)
        wait_until(lambda: fleet.state(0).east_m > s.east_m + 9.7, 30)
        # offboard velocity control
        offboard.set_velocity_ned(VelocityNedYaw(0.0, -2.0, 0.0, 0.0))
        wait_until(lambda: abs(fleet.state(0).ve_m_s + 2.0) < 0.05, 20)
        offboard.stop()

        action.land()
        wait_until(lambda: not telemetry.armed(), 60)
        wait_until(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 5)
        assert fleet.state(0).down_m == pytest.approx(0.0, abs=1e-6)


def _waypoint(lat: float, lon: float, alt: float) -> Any:
    nan = math.nan
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=alt,
        speed_m_s=6.0,
        is_fly_through=True,
        gimbal_pitch_deg=nan,
        gimbal_yaw_deg=nan,
        camera_action=MissionItem.CameraAction.NONE,
        loiter_time_s=nan,
        camera_photo_interval_s=nan,
        acceptance_radius_m=1.0,
        yaw_deg=nan,
        camera_photo_distance_m=nan,
        vehicle_action=MissionItem.VehicleAction.NONE,
    )


@pytest.mark.timeout(90)
def test_mavsdk_mission_plugin_flies_a_px4_mission(sdk: Any) -> None:
    """MAVSDK's Mission plugin targets PX4 (ArduPilot missions are tested via pymavlink)."""
    base = free_port_base(1)
    cfg = FleetConfig(
        count=1,
        flavour="px4",
        base_port=base,
        ekf_delay_s=0.0,
        speedup=6.0,
        params=(("RTL_RETURN_ALT", 10.0), ("MPC_LAND_SPEED", 2.0)),
    )
    with Fleet(cfg) as fleet:
        sdk.add_any_connection(f"udpin://127.0.0.1:{base}")
        system = sdk.first_autopilot(10.0)
        assert system is not None
        action, mission, telemetry = Action(system), Mission(system), Telemetry(system)
        home = fleet.state(0).home
        deg_n = 1.0 / 111_195.0
        deg_e = deg_n / math.cos(math.radians(home.lat_deg))
        plan = MissionPlan(
            [
                _waypoint(home.lat_deg + 15 * deg_n, home.lon_deg, 8.0),
                _waypoint(home.lat_deg + 15 * deg_n, home.lon_deg + 15 * deg_e, 8.0),
            ]
        )
        mission.set_return_to_launch_after_mission(True)
        mission.upload_mission(plan)
        _arm(action)
        mission.start_mission()
        wait_until(mission.is_mission_finished, 40)
        assert mission.mission_progress().current == 2
        s = fleet.state(0)
        assert (s.north_m, s.east_m) == pytest.approx((15.0, 15.0), abs=1.5)
        wait_until(lambda: not telemetry.armed(), 40)  # RTL after the mission
        s = fleet.state(0)
        assert math.hypot(s.north_m, s.east_m) < 1.0

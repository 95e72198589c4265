"""MAVSDK (the native C++ core through the ``mavsdk`` 4.x binding) flies the mock."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest

from sitl_mock import Fleet, FleetConfig, Mode

from .helpers import free_udp_base, wait_until

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action, ActionError  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402


@pytest.fixture
def sdk() -> Iterator[Any]:
    instance = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    yield instance
    instance.destroy()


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
    base = free_udp_base(1)
    cfg = FleetConfig(count=1, flavour=flavour, base_port=base, ekf_delay_s=3.0, speedup=3.0,
                      params=(("LAND_SPEED", 150.0),) if flavour == "ardupilot" else ())
    with Fleet(cfg) as fleet:
        sdk.add_any_connection(f"udpin://127.0.0.1:{base}")
        system = sdk.first_autopilot(10.0)
        assert system is not None
        action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)
        home = fleet.state(0).home
        def known_position() -> Any:
            pos = telemetry.position()
            return None if math.isnan(pos.latitude_deg) else pos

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
        assert telemetry.landed_state() == LandedState.ON_GROUND
        assert fleet.state(0).down_m == pytest.approx(0.0, abs=1e-6)

"""Start-up refusals against the strict mock itself, both flavours (not only the scripted peer).

A wrong system id names the ids heard; a vehicle that is not a copter is
refused and sent no mode change and no arm command (from the mock's record);
the serial path over the mock's pseudo-terminal connects for PX4 too.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base
from sitl_mock import Fleet, FleetConfig

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]

FLAVOURS = ["ardupilot", "px4"]


def start(fleet: FleetConfig, url: str, sysid: int = 1, limit_s: float = 3.0) -> Flight:
    """Connect UAV 0's flight layer to ``url`` as system ``sysid``; the link is closed after."""
    cfg = load("config/demo.toml", [f"mavlink.startup_timeout_s={limit_s}", "mavlink.progress_s=1"])
    link = MavlinkLink(url, sysid)
    flight = Flight(cfg, 0, link)
    try:
        flight.connect()
    finally:
        link.close()
    return flight


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_wrong_system_id_names_the_system_heard(flavour: str) -> None:
    fc = FleetConfig(count=1, flavour=flavour, base_port=free_port_base(1), ekf_delay_s=0.0)
    with Fleet(fc):
        flight = start(fc, f"udpin://127.0.0.1:{fc.base_port}", sysid=3)
    assert flight.failed is not None and "heard systems 1 but not 3" in flight.failed


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_fixed_wing_is_refused_and_never_commanded(flavour: str) -> None:
    fc = FleetConfig(
        count=1, flavour=flavour, base_port=free_port_base(1), ekf_delay_s=0.0,
        mav_type=mav.MAV_TYPE_FIXED_WING,
    )  # fmt: skip
    with Fleet(fc) as fleet:
        flight = start(fc, f"udpin://127.0.0.1:{fc.base_port}")
        assert flight.failed is not None and "FIXED_WING, not a copter" in flight.failed
        sent = [e for e in fleet.received(0) if e.compid == 191]
    assert not [
        e for e in sent if e.is_mode_change or e.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    ]


@pytest.mark.slow
@pytest.mark.parametrize("flavour", FLAVOURS)
def test_the_serial_path_over_the_mocks_pty(flavour: str) -> None:
    fc = FleetConfig(
        count=1, flavour=flavour, base_port=free_port_base(1), ekf_delay_s=0.5, pty=True
    )
    with Fleet(fc) as fleet:
        flight = start(fc, f"serial://{fleet.pty_path(0)}:115200", limit_s=20.0)
        assert flight.failed is None, flight.failed
        assert flight.fence == "enabled", "a whole mission upload over the serial path"

"""A position is as old as its report: what the monitor and the neighbours judge (issue 15).

The safety monitor compares a neighbour's state with its plan at the state's
time, and counts the state's age into the neighbour's delay. A state stamped
when it is published claims its position fresh even when the autopilot's
telemetry is late or has stopped, so the node stamps it when the position
came from the autopilot (:meth:`agent.flight.Flight.fix`). Real parts: one
mock PX4 over UDP and the agent's MAVLink link.
"""

from __future__ import annotations

import time

import pytest

from agent.config import load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base
from sitl_mock import Fleet, FleetConfig
from tests.agent.link_peer import wait_until

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_a_fix_is_stamped_when_it_came_and_ages_while_the_telemetry_stops() -> None:
    base = free_port_base(2)
    cfg = load("config/demo.toml", ["mavlink.startup_timeout_s=30"])
    with Fleet(FleetConfig(count=1, flavour="px4", base_port=base, ekf_delay_s=0.5)) as fleet:
        link = MavlinkLink(f"udpin://127.0.0.1:{base}", 1)
        flight = Flight(cfg, 0, link)
        try:
            flight.connect()
            assert flight.failed is None, flight.failed
            ages = []
            for _ in range(20):  # 10 Hz telemetry: a fix is at most ~0.1 s old
                fix = flight.fix()
                assert fix is not None
                ages.append(time.time() - fix[2])
                time.sleep(0.05)
            assert min(ages) >= 0.0 and max(ages) < 0.3, ages
            fleet.inject(0, "link-loss", 2.0)
            t_lost = time.time()
            wait_until(lambda: time.time() - t_lost > 1.0, 5)
            fix = flight.fix()
            assert fix is not None
            assert time.time() - fix[2] > 0.9, "a stopped telemetry shows as an old position"
            wait_until(lambda: (f := flight.fix()) is not None and time.time() - f[2] < 0.3, 10,
                       "fresh positions again")  # fmt: skip
        finally:
            flight.close()
            link.close()

"""Start-up must not refuse a good autopilot in the instant between its heartbeat and its flavour.

Found hosting 7 agents per process: the reader thread marked the system as
heard before it set the flavour, and the start-up thread, reading both
without the lock, called it "an autopilot tpmp does not fly".
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.mavlink_link import MavlinkLink
from agent.preflight import connect_status
from gcs.local import free_port_base

pytestmark = pytest.mark.live


class Watched(set[int]):
    """A ``heard`` set that runs start-up's check the moment its own system is added."""

    def __init__(self, link: MavlinkLink) -> None:
        super().__init__()
        self.link = link
        self.seen: list[str | None] = []

    def add(self, uav: int) -> None:
        super().add(uav)
        if uav == self.link.sysid:
            self.seen.append(connect_status(self.link))  # raises on the race


def test_a_px4_heartbeat_is_never_seen_heard_without_its_flavour() -> None:
    link = MavlinkLink(f"udpin://127.0.0.1:{free_port_base(1)}", 1)
    try:
        watched = Watched(link)
        link.heard = watched
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = enc.heartbeat_encode(
            mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_STANDBY
        )
        frame = hb.pack(enc)
        link._on_message(hb, frame, ("127.0.0.1", 1), None)
        assert watched.seen and link.flavour is not None
    finally:
        link.close()

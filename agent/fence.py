"""The operating area as the autopilot's own geofence (MAVLink mission protocol, fence type).

Uploaded when the agent starts, so the autopilot enforces the area even if
the agent dies: MISSION_COUNT (mission_type FENCE), one MISSION_ITEM_INT
per vertex as NAV_FENCE_POLYGON_VERTEX_INCLUSION (param1 = vertex count)
for each MISSION_REQUEST(_INT) the autopilot sends, until its MISSION_ACK;
the last message is re-sent when the autopilot goes quiet (lossy links).
Enabling is the flavour's (:meth:`~agent.autopilots.Autopilot.enable_fence`):
ArduPilot's FENCE_TYPE (polygon; circle and ceiling only where they
cannot bite inside the area; restored afterwards) and DO_FENCE_ENABLE, PX4's
GF_ACTION. Removal is the flavour's disable, MISSION_CLEAR_ALL of the fence
type, and only then the fence's parameters restored. A refusal raises
:class:`~agent.errors.LinkError`; the flight layer logs and reports it and flies on.
"""

from __future__ import annotations

import queue
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.errors import LinkError
from agent.mavlink_link import MavlinkLink

__all__ = ["FENCE", "clear_fence", "install_fence", "remove_fence", "upload_fence"]

FENCE = mav.MAV_MISSION_TYPE_FENCE
"""The mission type of geofence items."""

_RETRIES = 5


_KINDS = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")


def _result(code: int) -> str:
    names = mav.enums["MAV_MISSION_RESULT"]
    return names[code].name if code in names else str(code)


def upload_fence(
    link: MavlinkLink, vertices: Sequence[tuple[float, float]], *, timeout_s: float = 1.5
) -> None:
    """Upload an inclusion polygon of (lat, lon) vertices; LinkError when refused or unanswered."""
    n = len(vertices)
    with link.messages(*_KINDS) as inbox:
        last: Any = link.mav.mission_count_encode(link.sysid, 1, n, FENCE)
        link.send(last)
        silent = 0
        while True:
            try:
                msg = inbox.get(timeout=timeout_s)
            except queue.Empty:
                silent += 1
                if silent > _RETRIES:
                    raise LinkError(
                        f"system {link.sysid} did not answer the fence upload"
                    ) from None
                link.send(last)
                continue
            if getattr(msg, "mission_type", FENCE) != FENCE:
                continue
            silent = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mav.MAV_MISSION_ACCEPTED:
                    raise LinkError(f"system {link.sysid} refused the fence: {_result(msg.type)}")
                return
            if not 0 <= msg.seq < n:
                raise LinkError(f"system {link.sysid} asked for fence item {msg.seq} of {n}")
            lat, lon = vertices[msg.seq]
            last = link.mav.mission_item_int_encode(
                link.sysid, 1, msg.seq, mav.MAV_FRAME_GLOBAL,
                mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, n, 0, 0, 0,
                round(lat * 1e7), round(lon * 1e7), 0.0, FENCE,
            )  # fmt: skip
            link.send(last)


def clear_fence(link: MavlinkLink, *, timeout_s: float = 1.5) -> None:
    """MISSION_CLEAR_ALL of the fence; LinkError when refused or unanswered."""
    with link.messages(*_KINDS) as inbox:
        for _ in range(_RETRIES):
            link.send(link.mav.mission_clear_all_encode(link.sysid, 1, FENCE))
            try:
                while (msg := inbox.get(timeout=timeout_s)).get_type() != "MISSION_ACK":
                    pass
            except queue.Empty:
                continue
            if msg.type != mav.MAV_MISSION_ACCEPTED:
                raise LinkError(
                    f"system {link.sysid} refused to clear the fence: {_result(msg.type)}"
                )
            return
        raise LinkError(f"system {link.sysid} did not answer the fence removal")


def install_fence(
    link: MavlinkLink, vertices: Sequence[tuple[float, float]], *, alt_m: float, reach_m: float
) -> str:
    """Upload and enable the fence the flavour's way: ``enabled``, or ``refused: <why>``.

    ``alt_m`` (flight altitude) and ``reach_m`` (farthest vertex from home) let
    the flavour keep the firmware's other fences out of the area's way.
    """
    if link.flavour is None:
        return "refused: no heartbeat yet"
    try:
        upload_fence(link, vertices)
        link.flavour.enable_fence(link, alt_m, reach_m)
    except LinkError as e:
        return f"refused: {e}"
    return "enabled"


def remove_fence(link: MavlinkLink) -> None:
    """Disable the fence the flavour's way, clear it, then put the fence's parameters back.

    In that order, so that the autopilot never enforces a fence half restored
    (our polygon with the owner's FENCE_TYPE or GF_ACTION). LinkError if the
    autopilot refuses a step; the parameters then stay as they were set.
    """
    if link.flavour is not None:
        link.flavour.disable_fence(link)
    clear_fence(link)
    failed = link.params.restore_fence()
    if failed:
        raise LinkError(f"fence parameters not restored: {', '.join(failed)}")

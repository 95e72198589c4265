"""The local control endpoint: fault injection and state queries from outside.

A UDP socket on 127.0.0.1 takes one JSON object per datagram and answers with
one JSON object. Requests::

    {"op": "fault", "vehicle": 3, "fault": "link-loss", "duration_s": 5}
    {"op": "clear", "vehicle": 3}
    {"op": "reboot", "vehicle": 3}
    {"op": "clock", "vehicle": 3, "offset_s": 2.5}     (SYSTEM_TIME runs 2.5 s ahead)
    {"op": "received", "vehicle": 3, "since_wall_s": 1765000000.0, "limit": 200}
                                          -> {"ok": true, "counts": [...], "entries": [...]}
    {"op": "status"}                      -> {"ok": true, "vehicles": [...], "late": {...}}

``received`` answers :meth:`~sitl_mock.record.ReceivedRecord.summary`: counts of
every message type per sender (link, peer address, sysid, compid) since
``since_wall_s`` (Unix time; default: all), and the newest ``limit`` commands
and mode changes with their parameters.

``vehicle`` is the 0-based index (system id − 1). Every answer has ``ok``;
errors add ``error``. :func:`request` is the client used by
``tpmp sitl fault``.
"""

from __future__ import annotations

import json
import logging
import socket
from typing import TYPE_CHECKING, Any

from sitl_mock.states import Fault

if TYPE_CHECKING:
    from sitl_mock.fleet import Fleet

__all__ = ["ControlServer", "request"]

log = logging.getLogger("sitl_mock")


class ControlServer:
    """Serves control requests for a fleet (driven by the fleet's runner thread)."""

    def __init__(self, fleet: Fleet, host: str, port: int) -> None:
        self.fleet = fleet
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def handle(self) -> None:
        """Answer every pending request."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                reply = self._dispatch(json.loads(data))
            except (ValueError, KeyError, TypeError, IndexError) as exc:
                log.warning("control: bad request %r: %s", data[:200], exc)
                reply = {"ok": False, "error": str(exc)}
            try:
                self.sock.sendto(json.dumps(reply).encode(), addr)
            except OSError as exc:
                log.info("control: reply to %s failed: %s", addr, exc)

    def _dispatch(self, req: dict[str, Any]) -> dict[str, Any]:
        op = req["op"]
        if op == "status":
            vehicles = [self._status(i) for i in range(self.fleet.count)]
            late = {"ticks": self.fleet.late_ticks, "worst_s": round(self.fleet.worst_late_s, 3)}
            return {"ok": True, "vehicles": vehicles, "late": late}
        index = int(req["vehicle"])
        if not 0 <= index < self.fleet.count:
            raise IndexError(f"no vehicle {index}")
        if op == "fault":
            self.fleet.inject(index, Fault(req["fault"]), float(req.get("duration_s", 0.0)))
            return {"ok": True}
        if op == "clear":
            self.fleet.clear_faults(index)
            return {"ok": True}
        if op == "reboot":
            self.fleet.reboot(index)
            return {"ok": True}
        if op == "clock":
            self.fleet.set_clock_offset(index, float(req["offset_s"]))
            return {"ok": True}
        if op == "received":
            since = float(req.get("since_wall_s", float("-inf")))
            limit = max(0, min(int(req.get("limit", 200)), 400))
            return {"ok": True, **self.fleet.received_summary(index, since, limit)}
        raise ValueError(f"unknown op {op!r}")

    def _status(self, i: int) -> dict[str, Any]:
        s = self.fleet.state(i)
        return {
            "vehicle": i,
            "sysid": self.fleet.sysid(i),
            "armed": s.armed,
            "mode": s.mode.value,
            "landed": s.landed_state.name,
            "north_m": s.north_m,
            "east_m": s.east_m,
            "down_m": s.down_m,
            "lat_deg": s.lat_deg,
            "lon_deg": s.lon_deg,
            "battery": s.battery_soc,
            "time_s": s.time_s,
            "booted": self.fleet.booted(i),
            "tcp_port": self.fleet.tcp_port(i),
            "pty": self.fleet.pty_path(i),
            "udp_port": self.fleet.vehicle_port(i),
            "signed": self.fleet.signed(i),
            "stats": self.fleet.stats(i),
        }


def request(
    port: int, payload: dict[str, Any], host: str = "127.0.0.1", timeout_s: float = 2.0
) -> dict[str, Any]:
    """Send one control request and return the decoded answer."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps(payload).encode(), (host, port))
        data, _ = sock.recvfrom(1 << 20)
    answer: dict[str, Any] = json.loads(data)
    return answer

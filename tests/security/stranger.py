"""A MAVLink stranger: raw UDP frames at one vehicle's port, signed with any key or none."""

from __future__ import annotations

import socket
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["FORCE_DISARM", "Stranger"]

FORCE_DISARM = 21196
"""COMPONENT_ARM_DISARM param2 that disarms a flying copter (both firmwares)."""

_SIGNING_EPOCH_S = 1_420_070_400


class Stranger:
    """One UDP socket aimed at ``127.0.0.1:port``; ``key`` None sends unsigned frames.

    Signed frames go out on stream (``link_id``, ``sysid``, 190), timestamped from
    the wall clock plus ``ahead_s``.
    """

    def __init__(
        self,
        port: int,
        *,
        key: bytes | None = None,
        sysid: int = 250,
        link_id: int = 7,
        ahead_s: float = 0.0,
    ) -> None:
        self.dest = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((time.time() + ahead_s - _SIGNING_EPOCH_S) * 1e5)
        self.parser = mav.MAVLink(None)  # no key: reads the vehicle's signed frames unchecked

    @property
    def address(self) -> str:
        """``host:port`` as the mock's received record names this sender."""
        host, port = self.sock.getsockname()
        return f"{host}:{port}"

    def send(self, msg: Any) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), self.dest)

    def command(self, target: int, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p))

    def force_disarm(self, target: int) -> None:
        self.command(target, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM)

    def acks(self, command: int, timeout_s: float) -> list[Any]:
        """COMMAND_ACKs for ``command`` that came back to this socket within ``timeout_s``."""
        out: list[Any] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            try:
                msgs = self.parser.parse_buffer(data) or []
            except mav.MAVError:
                continue
            out += [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]
        return out

    def close(self) -> None:
        self.sock.close()

"""The MAVLink link to one autopilot: frames in and out, as a well-behaved companion.

The agent owns its codec (one MAVLink 2 object from the start, so a signing
key is never dropped, as pymavlink's ``auto_mavlink_version`` does) and its
transport (:mod:`agent.transports`), so it sees every frame: each is checked
(CRC, signature when a key is set, sender), counted when refused
(:attr:`MavlinkLink.stats`), logged to the .tlog, then folded into the
:class:`~agent.telemetry.Telemetry` (:mod:`agent.inbound`). Only system
``sysid`` component 1 is believed; with ``udpin`` the link locks to the
address of the autopilot's first heartbeat and ignores other senders.

The link has no thread of its own: a :class:`~agent.pump.Pump` (the
link's own, or one a host shares between its agents) reads it and runs its
housekeeping, which sends a 1 Hz HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER
from component 191 and keeps the telemetry requested
(:class:`~agent.streams.StreamKeeper`), again after a link gap or a reboot
(time since boot going backwards). Commands wait for the COMMAND_ACK that
matches their command *and* is addressed to us (:mod:`agent.commands`).
After :meth:`release` the link sends nothing but heartbeats, parameter
restores and REQUEST_DATA_STREAM: the vehicle is the operator's.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

if TYPE_CHECKING:
    from agent.config import SwarmConfig

from agent.autopilots import Autopilot
from agent.commands import Microservices
from agent.errors import LinkError
from agent.inbound import (
    HEARTBEAT_TIMEOUT_S,
    ONBOARD_COMPUTER,
    READER_GRACE_S,
    Codec,
    Inbound,
)
from agent.params import ParamGuard
from agent.pump import Pump
from agent.streams import DataStream, StreamKeeper
from agent.telemetry import Telemetry
from agent.tlog import Tlog
from agent.transports import Address, Framer, open_transport
from agent.urls import Url, parse_url

__all__ = ["HEARTBEAT_TIMEOUT_S", "ONBOARD_COMPUTER", "MavlinkLink", "Telemetry", "open_link"]

log = logging.getLogger("tpmp.mavlink")

_RELEASED_OK = frozenset(
    {
        mav.MAVLINK_MSG_ID_HEARTBEAT,
        mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
        mav.MAVLINK_MSG_ID_PARAM_SET,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    }
)
_POS_VEL = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
_SIGNING_EPOCH_S = 1_420_070_400

KEEP_S = 0.1
"""The link's housekeeping runs this often: the heartbeat's and the stream requests' clock."""


class MavlinkLink(Inbound, Microservices):
    """One MAVLink connection to one autopilot (system ``sysid``, component 1)."""

    def __init__(
        self,
        url: str | Url,
        sysid: int,
        *,
        signing_key: bytes | None = None,
        provision_signing: bool = False,
        tlog: str | None = None,
        position_hz: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        pump: Pump | None = None,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise LinkError("a MAVLink signing key is 32 bytes")
        try:
            self.url = parse_url(url) if isinstance(url, str) else url
        except ValueError as e:
            raise LinkError(str(e)) from None
        self.sysid = sysid
        self.clock = clock
        self.wall_clock = wall_clock
        self.position_hz = position_hz
        try:
            self.transport = open_transport(self.url)
        except (OSError, ValueError) as e:  # pyserial's SerialException is an OSError
            raise LinkError(f"cannot open MAVLink link {self.url}: {e}") from e
        self.tlog = Tlog(tlog, wall_clock=wall_clock) if tlog else None
        self.mav = Codec(self, srcSystem=sysid, srcComponent=ONBOARD_COMPUTER)
        self.signing_key = signing_key
        self.provision_signing = provision_signing and signing_key is not None
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = self._signing_now()
        self.stats: Counter[str] = Counter()
        """Refused frames by reason: ``unsigned``, ``bad_signature``, ``foreign`` (another
        address on udpin), ``malformed``; and ``suppressed`` sends after :meth:`release`."""
        self.heard: set[int] = set()
        """System ids whose autopilot heartbeats arrived (to name a wrong ``sysid``)."""
        self.flavour: Autopilot | None = None
        self.streams: StreamKeeper | None = None
        self.clock_offset_s: float | None = None
        """Autopilot GPS time minus our wall clock (SYSTEM_TIME), None until reported."""
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=32)
        self.released = False
        self.reboots = 0
        self.last_gap_t = -1e9
        """When the autopilot was last heard again after a silence (or a reboot)."""
        self.looked_at = self.clock()
        """When the reader last started looking at the transport."""
        self.handling = False
        """Whether the reader holds bytes it took and has not decoded yet."""
        self.params = ParamGuard(self)
        """Parameters the agent changed, restored with ``params.restore()``."""
        self._telemetry = Telemetry()
        self._acks: dict[int, int] = {}
        self._params: dict[str, tuple[float, int]] = {}
        """The latest PARAM_VALUE of each name: (param_value as sent, param_type)."""
        self._listeners: list[Callable[[Any, float], None]] = []
        self._cond = threading.Condition()
        self._tx = threading.Lock()
        self._framers: dict[Address | None, Framer] = {}
        self._waited: Counter[int] = Counter()
        """Message ids a :meth:`messages` block waits for (decoded while it runs)."""
        self._last_provision = -1e9
        self._closed = threading.Event()
        self._next_heartbeat = self.clock()
        self._own_pump = pump is None
        self.pump = pump if pump is not None else Pump(name=f"mavlink-{sysid}")
        """What reads this link and runs its housekeeping (and the flight's setpoints)."""
        self.pump.add_link(self)
        self._housekeeping = self.pump.every(KEEP_S, self._keep, f"housekeeping of {sysid}")

    # -- bytes out -----------------------------------------------------------------

    def _signing_now(self) -> int:
        return max(0, int((self.wall_clock() - _SIGNING_EPOCH_S) * 100_000))

    def write(self, buf: bytes) -> None:
        """pymavlink's file interface: one packed frame to the autopilot (and the tlog)."""
        self.transport.send(buf)
        if self.tlog is not None:
            self.tlog.write(buf)

    def send(self, msg: Any) -> None:
        """Pack, sign and send one message (dropped after :meth:`release` unless harmless)."""
        if self.released and msg.get_msgId() not in _RELEASED_OK:
            self.stats["suppressed"] += 1
            return
        with self._tx:
            if self.signing_key is not None:
                self.mav.signing.timestamp = max(self.mav.signing.timestamp, self._signing_now())
            self.mav.send(msg)

    def release(self) -> None:
        """Send no more commands or setpoints, for good (the operator has the vehicle)."""
        self.released = True

    # -- housekeeping --------------------------------------------------------------

    def _keep(self) -> None:
        """The pump's call every :data:`KEEP_S`: the heartbeat when due, the streams' requests."""
        now = self.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.send(
                self.mav.heartbeat_encode(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER,
                    mav.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mav.MAV_STATE_ACTIVE,
                )
            )
        with self._cond:
            keeper = self.streams
            due = keeper.requests(now, messages_only=self.released) if keeper else []
        for r in due:
            if isinstance(r, DataStream):
                self.send(self.mav.request_data_stream_encode(self.sysid, 1, r.stream, r.hz, 1))
            else:
                self.send(
                    self.mav.command_long_encode(
                        self.sysid,
                        1,
                        mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        0,
                        r.msg_id,
                        1e6 / r.hz,
                        0,
                        0,
                        0,
                        0,
                        0,
                    )
                )

    @property
    def telemetry(self) -> Telemetry:
        """The latest telemetry (a frozen snapshot)."""
        with self._cond:
            return self._telemetry

    def position_silence(self) -> float:
        """Seconds the autopilot has sent no position report, as far as the reader has looked.

        0 before the first report. While bytes wait for the reader (unread in the socket,
        or taken and not yet decoded: a process too loaded to run it on time), what came
        since its last look is unknown, not silent: up to :data:`READER_GRACE_S` of that
        time does not count. A reader waiting on an empty socket has seen all there is.
        """
        t = self.telemetry.position_t
        if t <= 0:
            return 0.0
        now = self.clock()
        silent = now - t
        if self.handling or self.transport.pending():
            silent -= min(max(0.0, now - self.looked_at), READER_GRACE_S)
        return max(0.0, silent)

    def reader_status(self) -> str:
        """How the reader stands, for the log line of a lost link: when it last looked,
        whether bytes wait for it, when the last position and heartbeat came."""
        now = self.clock()
        t = self.telemetry
        return (
            f"last looking {now - self.looked_at:.2f} s ago, "
            f"{'handling bytes' if self.handling else 'not handling'}, "
            f"{'bytes waiting' if self.transport.pending() else 'nothing waiting'}; "
            f"last position {now - t.position_t:.2f} s ago, "
            f"last heartbeat {now - t.heartbeat_t:.2f} s ago"
        )

    def alive(self) -> bool:
        """True while heartbeats keep coming."""
        return self.clock() - self.telemetry.heartbeat_t < HEARTBEAT_TIMEOUT_S

    def setpoint(
        self, lat: float, lon: float, alt_rel: float, vn: float, ve: float, vd: float
    ) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: position with velocity feed-forward."""
        self.send(
            self.mav.set_position_target_global_int_encode(
                0,
                self.sysid,
                1,
                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                _POS_VEL,
                round(lat * 1e7),
                round(lon * 1e7),
                alt_rel,
                vn,
                ve,
                vd,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def close(self) -> None:
        """Leave the pump (closing it if it is the link's own), close the transport and tlog."""
        self._closed.set()
        self.pump.cancel(self._housekeeping)
        self.pump.remove_link(self)
        if self._own_pump:
            self.pump.close()
        with contextlib.suppress(Exception):
            self.transport.close()
        if self.tlog is not None:
            self.tlog.close()


def open_link(
    cfg: SwarmConfig, uav_id: int, *, signing_key: bytes | None = None, pump: Pump | None = None
) -> MavlinkLink:
    """The link of one airframe as configured (URL and baud, [mavlink] keys, the tlog), read
    by ``pump`` (a host's, shared) or by a pump of its own."""
    uav = cfg.uav(uav_id)
    return MavlinkLink(
        parse_url(uav.mavlink, baud=uav.baud),
        uav.sysid,
        signing_key=signing_key,
        provision_signing=cfg.link.provision_signing,
        tlog=cfg.link.tlog,
        position_hz=cfg.link.position_hz,
        pump=pump,
    )

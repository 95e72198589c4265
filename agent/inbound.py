"""The receiving half of :class:`~agent.mavlink_link.MavlinkLink` (a mixin): frames in.

Every chunk from the transport is cut into frames and decoded by the link's
own MAVLink 2 object, which checks CRC and, with a key, the signature. A
refused frame is counted by reason. Only system ``sysid`` component 1 is
believed; with ``udpin`` the link locks to the address of the autopilot's
first heartbeat and counts (``foreign``) and ignores any other sender. A
heartbeat after a silence, or time since boot going backwards (a reboot),
starts the telemetry requests over.

Over UDP a datagram holds whole frames, so a frame of a message the agent never
reads (PX4 streams ATTITUDE, LOCAL_POSITION_NED and more to an onboard link) is
counted (``skipped``) and not decoded: an idle hovering agent's largest Python cost
was pymavlink decoding them. Streams (TCP, serial) and a link that keeps a tlog
decode every frame: a stream's false frame start is found only by its CRC.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections import Counter, deque
from collections.abc import Callable, Iterator
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilots import Autopilot, flavour_for
from agent.pump import READER_LATE_S
from agent.streams import StreamKeeper, streams_for
from agent.telemetry import Telemetry, update
from agent.tlog import Tlog
from agent.transports import Address, Framer, Transport, UdpInTransport, UdpOutTransport
from agent.urls import Url

__all__ = [
    "HEARTBEAT_TIMEOUT_S",
    "ONBOARD_COMPUTER",
    "READ",
    "READER_GRACE_S",
    "READER_LATE_S",
    "REBOOT_BACKSTEP_MS",
    "Codec",
    "Inbound",
]

log = logging.getLogger("tpmp.mavlink")

HEARTBEAT_TIMEOUT_S = 3.0
"""The link counts as lost when no heartbeat came for this long."""

READER_GRACE_S = 0.5
"""At most this much of the time since the reader last looked is not counted as the
autopilot's position silence while bytes wait for it, unread in the socket or undecoded in its
hands (:meth:`agent.mavlink_link.MavlinkLink.position_silence`); past it, the silence counts
whoever is to blame."""

REBOOT_BACKSTEP_MS = 5000
"""Time since boot going back by more than this means the autopilot rebooted."""

ONBOARD_COMPUTER = mav.MAV_COMP_ID_ONBOARD_COMPUTER
"""Our MAVLink component id (191): a companion computer, as MAVSDK and mavlink-router expect."""


class Codec(mav.MAVLink):  # type: ignore[misc]
    """pymavlink's MAVLink 2 codec, checking signatures in the firmware's order.

    pymavlink keeps a stream's timestamp before it compares the signature, so
    one badly signed frame naming the autopilot's stream with a future
    timestamp (a stranger's, before ``udpin`` locks onto the autopilot) made
    every real frame after it look replayed: the link never connected. The C
    library compares the signature first; so does this, leaving the stream's
    timestamp as it was when a frame is refused.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        stream = (msgbuf[-13], srcSystem, srcComponent)
        before = self.signing.stream_timestamps.get(stream)
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if not ok:
            if before is None:
                self.signing.stream_timestamps.pop(stream, None)
            else:
                self.signing.stream_timestamps[stream] = before
        return ok


READ = frozenset(
    getattr(mav, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "GPS_RAW_INT", "EKF_STATUS_REPORT",
        "ESTIMATOR_STATUS", "SYSTEM_TIME", "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT",
    )
)  # fmt: skip
"""The messages the link always decodes: those it folds into its telemetry or answers to
(plus the streams it asks for, and what a :meth:`Inbound.messages` block waits for)."""
_IDS = {cls.msgname: msg_id for msg_id, cls in mav.mavlink_map.items()}


def _header(frame: bytes) -> tuple[int, int, int, bool]:
    """(sysid, compid, msgid, signed) read from a frame's header."""
    if frame[0] == 0xFD and len(frame) >= 10:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16, bool(frame[2] & 1)
    if len(frame) >= 6:
        return frame[3], frame[4], frame[5], False
    return -1, -1, -1, False


class Inbound:
    """Frames in: decoding, checks, counters, telemetry; over the attributes below."""

    url: Url
    sysid: int
    mav: Any
    transport: Transport
    tlog: Tlog | None
    clock: Callable[[], float]
    wall_clock: Callable[[], float]
    position_hz: float
    signing_key: bytes | None
    provision_signing: bool
    stats: Counter[str]
    heard: set[int]
    flavour: Autopilot | None
    streams: StreamKeeper | None
    clock_offset_s: float | None
    statustexts: deque[tuple[float, int, str]]
    reboots: int
    last_gap_t: float
    looked_at: float
    handling: bool
    _telemetry: Telemetry
    _acks: dict[int, int]
    _params: dict[str, tuple[float, int]]
    _listeners: list[Callable[[Any, float], None]]
    _cond: threading.Condition
    _framers: dict[Address | None, Framer]
    _waited: Counter[int]
    _last_provision: float
    send: Callable[[Any], None]
    _signing_now: Callable[[], int]

    # -- bytes in ------------------------------------------------------------------

    def fileno(self) -> int | None:
        """The transport's descriptor for the pump to poll (None while it has none)."""
        return self.transport.fileno()

    def look(self) -> None:
        """The pump's look at the transport, bytes waiting: take and decode them.

        :attr:`looked_at` moves to the moment of the read only once what it took is
        decoded: until then those bytes (up to a stall's worth: the process was late)
        are unknown, not silence, from the look before.
        """
        self.handling = True
        taken = self.clock()
        try:
            chunks = self.transport.recv(0.0)
        except OSError as e:
            self.handling = False
            log.warning("MAVLink read error on %s: %s", self.url, e)
            return
        for data, addr in chunks:
            try:
                self._on_chunk(data, addr)
            except Exception as e:  # remote bytes must never end the reader
                self.stats["malformed"] += 1
                log.warning("MAVLink frame from %s refused: %r", addr or self.url, e)
        self.looked_at = taken
        self.handling = False

    def late(self, late: float) -> None:
        """The process ran the reader ``late`` s after its poll was due: it is overloaded."""
        self.stats["reader_late"] += 1
        n = self.stats["reader_late"]
        if n & (n - 1) == 0:  # the 1st, 2nd, 4th, 8th ...
            log.warning(
                "MAVLink reader of system %d ran %.2f s late (%d times so far): the companion "
                "computer is overloaded; reports wait in the socket meanwhile",
                self.sysid,
                late,
                n,
            )

    def _on_chunk(self, data: bytes, addr: Address | None) -> None:
        udpin = self.transport if isinstance(self.transport, UdpInTransport) else None
        if udpin is not None and udpin.peer is not None and addr != udpin.peer:
            self.stats["foreign"] += 1
            return
        framer = self._framers.setdefault(addr if udpin is None else None, Framer())
        if udpin is not None:
            framer = Framer()  # a datagram holds whole frames
        frames = framer.feed(data)
        skip = self.tlog is None and isinstance(self.transport, (UdpInTransport, UdpOutTransport))
        while frames:
            frame = frames.pop(0)
            if skip and not self._reads(_header(frame)[2]):
                self.stats["skipped"] += 1
                continue
            try:
                msg = self.mav.decode(bytearray(frame))
            except mav.MAVError as e:
                if "signature" in str(e):
                    self._refused_signature(frame, addr, udpin)
                    continue
                frames = framer.skip(frame) + frames if "CRC" in str(e) else frames
                self.stats["malformed"] += 1
                continue
            if isinstance(msg, mav.MAVLink_unknown):
                continue
            self._on_message(msg, frame, addr, udpin)

    def _reads(self, msg_id: int) -> bool:
        """Whether a message of this id is decoded: read always, streamed, or waited for."""
        streams = self.streams
        return (
            msg_id in READ
            or (streams is not None and msg_id in streams.ids)
            or self._waited[msg_id] > 0
        )

    def _refused_signature(
        self, frame: bytes, addr: Address | None, udpin: UdpInTransport | None
    ) -> None:
        sysid, comp, msgid, signed = _header(frame)
        reason = "bad_signature" if signed else "unsigned"
        self.stats[reason] += 1
        n = self.stats[reason]
        if n & (n - 1) == 0:  # the 1st, 2nd, 4th, 8th ...: a flood costs a few lines
            log.warning(
                "%s: refused %d %s frame(s) so far (latest: system %d component %d message %d "
                "from %s)",
                self.url,
                n,
                "badly signed or replayed" if signed else "unsigned",
                sysid,
                comp,
                msgid,
                f"{addr[0]}:{addr[1]}" if addr is not None else "the link",
            )
        if (
            not signed
            and self.provision_signing
            and (sysid, comp, msgid) == (self.sysid, 1, mav.MAVLINK_MSG_ID_HEARTBEAT)
            and self.clock() - self._last_provision > 1.0
        ):
            self._last_provision = self.clock()
            assert self.signing_key is not None
            log.warning("system %d sends unsigned: provisioning its signing key", sysid)
            if udpin is not None and udpin.peer is None and addr is not None:
                udpin.lock(addr)  # provisioning is opted into for a trusted first link
            self.send(
                self.mav.setup_signing_encode(sysid, 1, list(self.signing_key), self._signing_now())
            )

    def _on_message(
        self, msg: Any, frame: bytes, addr: Address | None, udpin: UdpInTransport | None
    ) -> None:
        src, comp, kind = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        autopilot_hb = (
            kind == "HEARTBEAT"
            and comp == 1
            and msg.type not in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER)
        )
        if autopilot_hb and src != self.sysid:
            self.heard.add(src)
        if src != self.sysid or comp != 1:
            return
        if udpin is not None and udpin.peer is None:
            if not autopilot_hb:
                return
            if addr is None:
                return
            udpin.lock(addr)
            log.info("%s: locked to the autopilot at %s:%d", self.url, addr[0], addr[1])
        if self.tlog is not None:
            self.tlog.write(frame)
        now = self.clock()
        restart = False  # the streams are asked for again only after the listeners ran
        with self._cond:
            before = self._telemetry
            t = update(before, msg, now)
            self._telemetry = t  # before the flavour: start-up reads both without the lock
            if autopilot_hb:
                restart = self._on_heartbeat(msg, before, now)
                # only now: start-up reads "heard but no flavour" as an autopilot we do not fly
                self.heard.add(src)
            if 0 <= t.boot_ms < before.boot_ms - REBOOT_BACKSTEP_MS:
                self.reboots += 1
                self.last_gap_t = now
                log.warning("system %d rebooted: asking for telemetry again", self.sysid)
                restart = True
            if self.streams is not None:
                self.streams.seen(msg.get_msgId(), now)
            if kind == "COMMAND_ACK":
                if msg.target_system in (0, self.sysid) and msg.target_component in (
                    0,
                    ONBOARD_COMPUTER,
                ):
                    self._acks[msg.command] = msg.result
            elif kind == "PARAM_VALUE":
                self._params[msg.param_id] = (msg.param_value, msg.param_type)
            elif kind == "STATUSTEXT":
                self.statustexts.append((now, msg.severity, msg.text))
                log.info("autopilot %d: %s", self.sysid, msg.text)
            elif kind == "SYSTEM_TIME" and msg.time_unix_usec > 0:
                self.clock_offset_s = msg.time_unix_usec / 1e6 - self.wall_clock()
            self._cond.notify_all()
        for listener in list(self._listeners):
            listener(msg, now)
        if restart:  # after the take-over watch saw this report: a vehicle it finds no longer
            with self._cond:  # ours is asked by REQUEST_DATA_STREAM only, never by a command
                if self.streams is not None:
                    self.streams.restart(now)

    def _on_heartbeat(self, msg: Any, before: Telemetry, now: float) -> bool:
        """Fold an autopilot heartbeat in; True if the streams are to be asked for again."""
        if self.flavour is None:
            with contextlib.suppress(ValueError):
                self.flavour = flavour_for(msg.autopilot)
                self.streams = StreamKeeper(
                    streams_for(self.position_hz, self.flavour.estimator_msg)
                )
                return True
        elif now - before.heartbeat_t > HEARTBEAT_TIMEOUT_S:
            log.warning("system %d heard again after a gap: asking for telemetry", self.sysid)
            self.last_gap_t = now
            return True
        return False

    def add_listener(self, fn: Callable[[Any, float], None]) -> None:
        """Call ``fn(msg, now)`` on the pump's thread for every message from the autopilot."""
        self._listeners.append(fn)

    @contextlib.contextmanager
    def messages(self, *kinds: str) -> Iterator[queue.Queue[Any]]:
        """A queue of the autopilot's messages of these types, filled while the block runs."""
        inbox: queue.Queue[Any] = queue.Queue()
        ids = [_IDS[k] for k in kinds]

        def on(msg: Any, now: float) -> None:
            if msg.get_type() in kinds:
                inbox.put(msg)

        self._waited.update(ids)
        self._listeners.append(on)
        try:
            yield inbox
        finally:
            self._listeners.remove(on)
            self._waited.subtract(ids)

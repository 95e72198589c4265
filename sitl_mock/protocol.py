"""MAVLink semantics of one vehicle, sans-IO: decoded messages in, replies out.

:meth:`VehicleProtocol.receive` takes one decoded pymavlink message and the
name of the link it came in on, and returns the messages to send back to its
sender (COMMAND_ACK, PARAM_VALUE, mission transfer replies);
:meth:`VehicleProtocol.tick` returns, per link, what is due to every listener
(telemetry streams, STATUSTEXT, mission progress). The vehicle's sim time is
the protocol's clock; the wall clock (for SYSTEM_TIME's GPS time) is injected.

Streams are per link, as in the firmware: a SET_MESSAGE_INTERVAL or
REQUEST_DATA_STREAM changes the link it arrived on (``udp`` is SERIAL0 with
the ``MAV1_*`` rates, ``tcp`` SERIAL1 / ``MAV2_*``, ``pty`` SERIAL2 /
``MAV3_*``). The ``observer`` link is the simulator's ground-truth tap, not a
firmware link: it always carries the full telemetry, even before the fix.
What the adapter must do beyond sending (reboot, a new signing key) is queued
in :attr:`VehicleProtocol.requests`.

Every refusal is one ``sitl_mock`` log line and a counter in :attr:`stats`;
nothing a peer sends can raise out of :meth:`receive`.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilots import stream_param_key
from sitl_mock.geo import ned_from_geo
from sitl_mock.mission import MissionTransfer
from sitl_mock.states import Result, Severity
from sitl_mock.telemetry import (
    BUILDERS,
    HEARTBEAT_ONLY_HZ,
    STREAM_PARAM_GROUPS,
    STREAMABLE,
    StreamScheduler,
    autopilot_version,
    gps_raw_int_before_fix,
    masked_before_fix,
    system_time,
)
from sitl_mock.values import (
    ItemReached,
    MissionCurrent,
    MissionItem,
    Outcome,
    RebootRequest,
    Request,
    Setpoint,
    SigningKeyRequest,
    Snapshot,
    StatusText,
)
from sitl_mock.vehicle import Vehicle

__all__ = ["LINK_CHANNELS", "OBSERVER", "Command", "VehicleProtocol"]

log = logging.getLogger("sitl_mock")
Message: TypeAlias = Any
"""A pymavlink message: untyped, its fields depend on the message type."""
FORCE_DISARM_MAGIC = 21196
_IGNORE_POS = 0b111
_IGNORE_VEL = 0b111000
_IGNORE_YAW = 1 << 10
_LOCAL_FRAMES = frozenset({1, 7, 8, 9})
_BODY_FRAMES = frozenset({8, 9})
_GLOBAL_AMSL = frozenset({0, 5})
_GLOBAL_RELATIVE = frozenset({3, 6, 10, 11})
LINK_CHANNELS = {"udp": 0, "tcp": 1, "pty": 2}
"""Firmware link name -> serial channel (``MAV<channel + 1>_*`` stream-rate parameters)."""
OBSERVER = "observer"
"""The simulator's read-only ground-truth link (full telemetry, never masked)."""
_FENCE_VERTEX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION


@dataclass(frozen=True, slots=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT, normalised: x/y in degrees for COMMAND_INT."""

    command: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    frame: int
    is_int: bool


class VehicleProtocol:
    """MAVLink message handling for one vehicle (system id ``vehicle`` index + 1)."""

    def __init__(
        self,
        vehicle: Vehicle,
        sysid: int,
        rates_hz: dict[int, float],
        *,
        strict: bool = True,
        links: Sequence[str] = ("udp",),
        observer: bool = False,
        unix_time: Callable[[], float] = time.time,
        mav_type: int = mavlink.MAV_TYPE_QUADROTOR,
        boot_offset_s: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.sysid = sysid
        self.ap = vehicle.ap
        self.strict = strict
        """Firmware behaviour (the default); False is the lenient pre-issue-13 mock."""
        self._unix_time = unix_time
        self.mav_type = mav_type
        """HEARTBEAT.type (a copter by default; a plane or rover to test a client's check)."""
        self.boot_offset_s = boot_offset_s
        """Vehicle time at which this firmware instance booted (after an in-flight reboot)."""
        firmware_hz = rates_hz if self.ap.streams_by_default or not strict else HEARTBEAT_ONLY_HZ
        self.links: dict[str, StreamScheduler] = {}
        for link in links:
            self.links[link] = StreamScheduler(firmware_hz, self._stream_params(link))
        if observer:  # ground truth: the position at the configured rate, and the heartbeat
            kept = (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
            self.links[OBSERVER] = StreamScheduler({m: rates_hz.get(m, 0.0) for m in kept})
        self.transfer = MissionTransfer(sysid)
        self.fence_items: tuple[MissionItem, ...] = ()
        self.requests: list[Request] = []
        """Work for the adapter (reboot, signing key), in arrival order; it takes them."""
        self.stats: Counter[str] = Counter()
        self._last_ignore_log = -math.inf
        self._booted = False
        self._handlers: dict[str, Callable[[Message, tuple[int, int]], list[Message]]] = {
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_local_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_global_target,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda m, s: [],
            "HEARTBEAT": lambda m, s: [],
            "SET_MODE": self._on_set_mode,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        if self.ap.has_stream_groups:
            self._handlers["REQUEST_DATA_STREAM"] = self._on_request_data_stream
        self._commands: dict[int, Callable[[Command], Outcome]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: lambda c: self.vehicle.takeoff(c.z),
            mavlink.MAV_CMD_NAV_LAND: lambda c: self.vehicle.land(),
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c: self.vehicle.return_to_launch(),
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_MISSION_START: lambda c: self.vehicle.start_mission(),
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
            mavlink.MAV_CMD_DO_FENCE_ENABLE: self._cmd_fence_enable,
        }
        self._link = next(iter(self.links), "udp")

    @property
    def streams(self) -> StreamScheduler:
        """The first firmware link's streams (``udp`` unless configured otherwise)."""
        return self.links[next(iter(self.links))]

    def _stream_params(self, link: str) -> dict[int, float]:
        """Group rates of ``link`` from its stream-rate parameters (ArduPilot)."""
        channel = LINK_CHANNELS.get(link)
        if not self.ap.has_stream_groups or channel is None:
            return {}
        table = self.vehicle.params
        return {
            group: table.si(stream_param_key(channel, suffix), 0.0)
            for suffix, group in STREAM_PARAM_GROUPS.items()
        }

    # ------------------------------------------------------------------ entry

    def receive(self, msg: Message, link: str = "udp") -> list[Message]:
        """Handle one message from a peer on ``link``; returns the replies for that peer."""
        self._link = link if link in self.links else next(iter(self.links))
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            self.stats["unhandled_message"] += 1
            log.debug("vehicle %d: %s not handled", self.sysid, msg.get_type())
            return []
        if getattr(msg, "target_system", 0) not in (0, self.sysid):
            return []
        if getattr(msg, "target_component", 0) not in (0, 1):
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            return handler(msg, src)
        except (ValueError, TypeError, OverflowError, struct.error) as exc:
            self.stats["bad_message"] += 1
            log.warning("vehicle %d: %s dropped: %s", self.sysid, msg.get_type(), exc)
            return []

    def tick(self) -> dict[str, list[Message]]:
        """Per link: queued events (STATUSTEXT, mission progress) and the streams now due."""
        out: list[Message] = []
        if not self._booted:
            self._booted = True
            if not self.ap.streams_by_default:
                # ArduPilot sends one TIMESYNC request on each link at start-up.
                out.append(mavlink.MAVLink_timesync_message(0, int(self.vehicle.now * 1e9)))
        for event in self.vehicle.drain_events():
            if isinstance(event, StatusText):
                out.append(self._statustext(event.severity, event.text))
            elif isinstance(event, ItemReached):
                out.append(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, MissionCurrent):
                out.append(
                    mavlink.MAVLink_mission_current_message(event.seq, len(self.vehicle.mission))
                )
        per_link: dict[str, list[Message]] = {}
        snap: Snapshot | None = None
        built: dict[tuple[int, bool], Message | None] = {}
        before_fix = self.strict and not self.vehicle.had_fix
        for link, streams in self.links.items():
            due = streams.due(self.vehicle.now)
            msgs = list(out)
            if due:
                if snap is None:
                    snap = self.vehicle.snapshot()
                masked = before_fix and link != OBSERVER
                for msg_id in due:
                    key = (msg_id, masked)
                    if key not in built:
                        built[key] = self._build(msg_id, snap, masked)
                    msg = built[key]
                    if msg is not None:
                        msgs.append(msg)
            if msgs:
                per_link[link] = msgs
        return per_link

    def _build(self, msg_id: int, snap: Snapshot, masked: bool) -> Message | None:
        """One telemetry message; None if the firmware would not have it now."""
        if msg_id in self.ap.unsupported_messages:
            return None
        if masked:
            if msg_id in self.ap.withheld_before_fix:
                return None
            if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
                return gps_raw_int_before_fix(snap, self.ap)
            snap = masked_before_fix(snap)
        if msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            unix = self._unix_time() if self.vehicle.had_fix else None
            return system_time(replace(snap, time_s=snap.time_s - self.boot_offset_s), unix)
        if msg_id == mavlink.MAVLINK_MSG_ID_FENCE_STATUS:
            return self._fence_status()
        if self.boot_offset_s:
            snap = replace(snap, time_s=snap.time_s - self.boot_offset_s)
        msg = BUILDERS[msg_id](snap, self.ap)
        if msg is not None and msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            msg.type = self.mav_type
        return msg

    def _fence_status(self) -> Message | None:
        if not self.vehicle.fence_enabled():
            return None
        breached = self.vehicle.fence_breached()
        return mavlink.MAVLink_fence_status_message(
            int(breached),
            self.vehicle.fence_breaches,
            mavlink.FENCE_BREACH_BOUNDARY if breached else mavlink.FENCE_BREACH_NONE,
            0,
        )

    def _statustext(self, severity: Severity, text: str) -> Message:
        return mavlink.MAVLink_statustext_message(int(severity), text.encode()[:50])

    # --------------------------------------------------------------- commands

    def _on_command(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            cmd = Command(
                msg.command,
                (msg.param1, msg.param2, msg.param3, msg.param4),
                msg.x / 1e7,
                msg.y / 1e7,
                msg.z,
                msg.frame,
                True,
            )
        else:
            cmd = Command(
                msg.command,
                (msg.param1, msg.param2, msg.param3, msg.param4),
                msg.param5,
                msg.param6,
                msg.param7,
                0,
                False,
            )
        replies: list[Message] = []
        handler = self._commands.get(cmd.command)
        if handler is not None:
            try:
                outcome = handler(cmd)
            except (ValueError, OverflowError) as exc:
                outcome = Outcome(Result.DENIED, f"bad parameters: {exc}")
        else:
            outcome, replies = self._query_command(cmd)
        ack = mavlink.MAVLink_command_ack_message(
            cmd.command, int(outcome.result), 0, 0, src[0], src[1]
        )
        if outcome.result is not Result.ACCEPTED:
            self.stats["refused_command"] += 1
            log.info(
                "vehicle %d: command %d %s: %s",
                self.sysid,
                cmd.command,
                outcome.result.name,
                outcome.text or "",
            )
        out = [ack, *replies]
        if outcome.text:
            out.append(self._statustext(Severity.WARNING, outcome.text))
        return out

    def _query_command(self, cmd: Command) -> tuple[Outcome, list[Message]]:
        """Commands that ask for data: REQUEST_MESSAGE, message intervals, capabilities."""
        p1, p2 = cmd.params[0], cmd.params[1]
        if cmd.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return Outcome(Result.ACCEPTED), [self._version()]
        if cmd.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p1) if math.isfinite(p1) else -1
            if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return Outcome(Result.ACCEPTED), [self._version()]
            if msg_id in STREAMABLE and msg_id not in self.ap.unsupported_messages:
                before_fix = self.strict and not self.vehicle.had_fix
                msg = self._build(msg_id, self.vehicle.snapshot(), before_fix)
                if msg is None:
                    return Outcome(Result.FAILED, None), []
                return Outcome(Result.ACCEPTED), [msg]
            return Outcome(Result.UNSUPPORTED, None), []
        if cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p1) if math.isfinite(p1) else -1
            interval = p2 / 1e6 if p2 > 0 else p2
            if msg_id in self.ap.unsupported_messages:
                return Outcome(Result.DENIED, None), []
            if self.links[self._link].set_interval(msg_id, interval, self.vehicle.now):
                return Outcome(Result.ACCEPTED), []
            return Outcome(Result.DENIED, None), []
        if cmd.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p1) if math.isfinite(p1) else -1
            interval = self.links[self._link].interval_s(msg_id)
            us = int(interval * 1e6) if interval > 0 else -1
            return Outcome(Result.ACCEPTED), [mavlink.MAVLink_message_interval_message(msg_id, us)]
        return Outcome(Result.UNSUPPORTED, None), []

    def _version(self) -> Message:
        return autopilot_version(self.vehicle.snapshot(), self.ap, self.sysid)

    def _cmd_arm(self, c: Command) -> Outcome:
        if c.params[0] == 1.0:
            return self.vehicle.arm()
        if c.params[0] == 0.0:
            return self.vehicle.disarm(force=c.params[1] == FORCE_DISARM_MAGIC)
        return Outcome(Result.DENIED, f"Arm: bad param1 {c.params[0]}")

    def _cmd_reboot(self, c: Command) -> Outcome:
        """PREFLIGHT_REBOOT_SHUTDOWN param1 = 1: reboot the autopilot (refused when armed)."""
        if c.params[0] != 1.0:
            return Outcome(Result.UNSUPPORTED, None)
        if self.vehicle.armed:
            return Outcome(self.ap.reboot_refused_when_armed, "Reboot: vehicle is armed")
        self.requests.append(RebootRequest())
        return Outcome(Result.ACCEPTED)

    def _cmd_fence_enable(self, c: Command) -> Outcome:
        if c.params[0] not in (0.0, 1.0):
            return Outcome(Result.DENIED, f"Fence: bad param1 {c.params[0]}")
        return self.vehicle.enable_fence(c.params[0] == 1.0)

    def _on_set_mode(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        """SET_MODE (the message): like DO_SET_MODE, ACKed with command = 11 (its id)."""
        if msg.target_system != self.sysid:
            return []
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            outcome = Outcome(Result.DENIED, "Set mode: custom mode flag missing")
        else:
            outcome = self.vehicle.set_mode(msg.custom_mode)
        if outcome.result is not Result.ACCEPTED:
            self.stats["refused_command"] += 1
            log.info("vehicle %d: SET_MODE %d %s", self.sysid, msg.custom_mode, outcome.result.name)
        out = [
            mavlink.MAVLink_command_ack_message(
                mavlink.MAVLINK_MSG_ID_SET_MODE, int(outcome.result), 0, 0, src[0], src[1]
            )
        ]
        if outcome.text:
            out.append(self._statustext(Severity.WARNING, outcome.text))
        return out

    def _on_setup_signing(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        """SETUP_SIGNING: store the key and use it at once; refused while armed.

        No ACK (the firmware sends none). A vehicle that already has a key only
        gets here with a correctly signed message: the endpoint dropped the rest.
        """
        if self.vehicle.armed:
            log.info("vehicle %d: SETUP_SIGNING refused while armed", self.sysid)
            return [self._statustext(Severity.WARNING, "ERROR: Won't setup signing when armed")]
        key = bytes(msg.secret_key)
        self.requests.append(SigningKeyRequest(key, int(msg.initial_timestamp)))
        return []

    def _on_request_data_stream(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        """REQUEST_DATA_STREAM (ArduPilot): a group's rate on this link; no reply."""
        if msg.start_stop == 0:
            hz = 0.0
        elif msg.req_message_rate > 0:
            hz = float(msg.req_message_rate)
        else:
            return []
        if not self.links[self._link].set_group_rate(msg.req_stream_id, hz, self.vehicle.now):
            log.info("vehicle %d: unknown data stream %d", self.sysid, msg.req_stream_id)
        return []

    def _cmd_set_mode(self, c: Command) -> Outcome:
        custom = self.ap.decode_set_mode(*c.params[:3])
        if custom is None:
            return Outcome(Result.DENIED, "Set mode: custom mode flag missing")
        return self.vehicle.set_mode(custom)

    def _cmd_reposition(self, c: Command) -> Outcome:
        if not c.is_int and not self.ap.reposition_as_long:
            return Outcome(Result.UNSUPPORTED, None)
        alt = c.z
        if c.is_int and c.frame in _GLOBAL_RELATIVE:
            alt = c.z + self.vehicle.home.alt_m
        elif c.is_int and c.frame not in _GLOBAL_AMSL:
            return Outcome(Result.DENIED, f"Reposition: unsupported frame {c.frame}")
        flags = int(c.params[1]) if math.isfinite(c.params[1]) else 0
        return self.vehicle.reposition(
            c.x,
            c.y,
            alt,
            change_mode=bool(flags & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
            speed_m_s=c.params[0],
            yaw_rad=c.params[3],
        )

    def _cmd_change_speed(self, c: Command) -> Outcome:
        kind = int(c.params[0]) if math.isfinite(c.params[0]) else -1
        return self.vehicle.change_speed(kind, c.params[1])

    def _cmd_set_current(self, c: Command) -> Outcome:
        if math.isfinite(c.params[0]) and self.vehicle.set_mission_current(int(c.params[0])):
            return Outcome(Result.ACCEPTED)
        return Outcome(Result.DENIED, "Mission: no such item")

    # -------------------------------------------------------------- setpoints

    def _on_local_target(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if msg.coordinate_frame not in _LOCAL_FRAMES:
            return self._drop_target(f"unsupported frame {msg.coordinate_frame}")
        mask = msg.type_mask
        k = self.vehicle.k
        use_pos = mask & _IGNORE_POS != _IGNORE_POS
        use_vel = mask & _IGNORE_VEL != _IGNORE_VEL
        x, y, z = msg.x, msg.y, msg.z
        vx, vy, vz = msg.vx, msg.vy, msg.vz
        if msg.coordinate_frame in _BODY_FRAMES:
            c, s = math.cos(k.yaw), math.sin(k.yaw)
            x, y = x * c - y * s, x * s + y * c
            vx, vy = vx * c - vy * s, vx * s + vy * c
        if msg.coordinate_frame != 1:
            x, y, z = x + k.pos[0], y + k.pos[1], z + k.pos[2]
        return self._apply_target(mask, use_pos, use_vel, (x, y, z), (vx, vy, vz), msg.yaw)

    def _on_global_target(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        frame = msg.coordinate_frame
        if frame not in _GLOBAL_AMSL | _GLOBAL_RELATIVE:
            return self._drop_target(f"unsupported frame {frame}")
        mask = msg.type_mask
        use_pos = mask & _IGNORE_POS != _IGNORE_POS
        pos = (math.nan, math.nan, math.nan)
        if use_pos:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            if abs(lat) > 90 or abs(lon) > 180:
                return self._drop_target(f"latitude/longitude out of range {lat}, {lon}")
            alt = msg.alt if frame in _GLOBAL_AMSL else msg.alt + self.vehicle.home.alt_m
            pos = self._ned(lat, lon, alt)
        use_vel = mask & _IGNORE_VEL != _IGNORE_VEL
        return self._apply_target(mask, use_pos, use_vel, pos, (msg.vx, msg.vy, msg.vz), msg.yaw)

    def _ned(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        return ned_from_geo(self.vehicle.home, lat, lon, alt)

    def _apply_target(
        self,
        mask: int,
        use_pos: bool,
        use_vel: bool,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        yaw: float,
    ) -> list[Message]:
        def axis(values: tuple[float, float, float], bit: int, use: bool) -> list[float | None]:
            return [v if use and not mask & (bit << i) else None for i, v in enumerate(values)]

        p = axis(pos, 1, use_pos)
        v = axis(vel, 8, use_vel)
        yaw_rad = yaw if not mask & _IGNORE_YAW else None
        try:
            sp = Setpoint(p[0], p[1], p[2], v[0], v[1], v[2], yaw_rad)
        except ValueError as exc:
            return self._drop_target(str(exc))
        if not self.vehicle.position_target(sp):
            self.stats["ignored_setpoint"] += 1
            if self.vehicle.now - self._last_ignore_log >= 5.0:
                self._last_ignore_log = self.vehicle.now
                log.info(
                    "vehicle %d: position target ignored in %s (landed=%s)",
                    self.sysid,
                    self.vehicle.mode.name,
                    self.vehicle.landed,
                )
        return []

    def _drop_target(self, why: str) -> list[Message]:
        self.stats["bad_setpoint"] += 1
        log.warning("vehicle %d: position target dropped: %s", self.sysid, why)
        return []

    # ------------------------------------------------------------- parameters

    def _param_value(self, name: str) -> Message:
        table = self.vehicle.params
        spec = table.spec(name)
        assert spec is not None
        wire, ptype = self.ap.encode_param(spec, table.value(name))
        return mavlink.MAVLink_param_value_message(
            name.encode(), wire, ptype, len(table), table.index(name)
        )

    def _on_param_list(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        return [self._param_value(spec.name) for spec in self.vehicle.params]

    def _on_param_read(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        table = self.vehicle.params
        if msg.param_index >= 0:
            specs = list(table)
            if msg.param_index >= len(specs):
                log.info("vehicle %d: no parameter #%d", self.sysid, msg.param_index)
                return []
            return [self._param_value(specs[msg.param_index].name)]
        name = _param_name(msg.param_id)
        if table.spec(name) is None:
            log.info("vehicle %d: no parameter %s", self.sysid, name)
            return []
        return [self._param_value(name)]

    def _on_param_set(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        table = self.vehicle.params
        name = _param_name(msg.param_id)
        spec = table.spec(name)
        if spec is None:
            self.stats["refused_param"] += 1
            log.info("vehicle %d: PARAM_SET of unknown %s refused", self.sysid, name)
            return []
        value = self.ap.decode_param(spec, msg.param_value)
        if table.set(name, value):
            self.apply_stream_param(name)
        else:
            self.stats["refused_param"] += 1
            log.info(
                "vehicle %d: PARAM_SET %s=%r refused (range %g..%g)",
                self.sysid,
                name,
                value,
                spec.minimum,
                spec.maximum,
            )
        return [self._param_value(name)]

    def apply_stream_param(self, name: str) -> None:
        """A set stream-rate parameter (``MAVn_*`` or ``SRn_*``) takes effect at once."""
        spec = self.vehicle.params.spec(name)
        if spec is None:
            return
        for link, channel in LINK_CHANNELS.items():
            for suffix, group in STREAM_PARAM_GROUPS.items():
                if spec.key == stream_param_key(channel, suffix) and link in self.links:
                    hz = self.vehicle.params.value(name)
                    self.links[link].set_group_rate(group, hz, self.vehicle.now)

    def _on_timesync(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if msg.tc1 != 0:
            return []
        return [mavlink.MAVLink_timesync_message(int(self.vehicle.now * 1e9), msg.ts1)]

    def _on_ping(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        """A PING with target 0 is a request: echo it back addressed to the sender."""
        if msg.target_system != 0:
            return []
        return [mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, src[0], src[1])]

    # ---------------------------------------------------------------- mission

    def _on_mission_count(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        out = self.transfer.on_count(msg, src)
        if msg.count == 0 and msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.vehicle.set_mission(())
        if msg.count == 0 and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self.load_fence(())
        return out

    def _on_mission_item(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        out, items = self.transfer.on_item(msg, src)
        if items is None:
            return out
        if self.transfer.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.vehicle.set_mission(items)
            return out
        why = _fence_problem(items)
        if why is not None:
            log.warning("vehicle %d: fence refused: %s", self.sysid, why)
            self.stats["refused_fence"] += 1
            return [
                mavlink.MAVLink_mission_ack_message(
                    src[0], src[1], mavlink.MAV_MISSION_INVALID, mavlink.MAV_MISSION_TYPE_FENCE
                )
            ]
        self.load_fence(items)
        return out

    def load_fence(self, items: tuple[MissionItem, ...]) -> None:
        """Use these fence items (after an upload, a clear, or a reboot from storage)."""
        self.fence_items = items
        home = self.vehicle.home
        polygon = tuple(
            ned_from_geo(home, it.x / 1e7, it.y / 1e7, home.alt_m)[:2] for it in items
        )
        self.vehicle.set_fence(polygon)

    def _on_mission_request_list(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            return self.transfer.on_request_list(msg, src, len(self.fence_items))
        return self.transfer.on_request_list(msg, src, len(self.vehicle.mission))

    def _on_mission_request(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if getattr(msg, "mission_type", 0) == mavlink.MAV_MISSION_TYPE_FENCE:
            return self.transfer.on_request(msg, src, self.fence_items, -1)
        return self.transfer.on_request(msg, src, self.vehicle.mission, self.vehicle.mission_seq)

    def _on_mission_clear(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        kind = msg.mission_type
        if kind in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self.vehicle.set_mission(())
        if kind in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_ALL):
            self.load_fence(())
        return [
            mavlink.MAVLink_mission_ack_message(
                src[0], src[1], mavlink.MAV_MISSION_ACCEPTED, kind
            )
        ]

    def _on_mission_set_current(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if not self.vehicle.set_mission_current(msg.seq):
            log.info("vehicle %d: MISSION_SET_CURRENT %d refused", self.sysid, msg.seq)
        return []


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")


def _fence_problem(items: tuple[MissionItem, ...]) -> str | None:
    """Why a fence upload cannot be used (None: one inclusion polygon, as supported)."""
    if not items:
        return None
    if any(it.command != _FENCE_VERTEX for it in items):
        return "only FENCE_POLYGON_VERTEX_INCLUSION items are supported"
    if len(items) < 3 or any(int(it.param1) != len(items) for it in items):
        return "one inclusion polygon of at least 3 vertices (param1 = vertex count) wanted"
    if any(abs(it.x) > 900_000_000 or abs(it.y) > 1_800_000_000 for it in items):
        return "vertex latitude/longitude out of range"
    return None

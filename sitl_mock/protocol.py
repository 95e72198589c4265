"""MAVLink semantics of one vehicle, sans-IO: decoded messages in, replies out.

:meth:`VehicleProtocol.receive` takes one decoded pymavlink message and returns
the messages to send back to its sender (COMMAND_ACK, PARAM_VALUE, mission
transfer replies); :meth:`VehicleProtocol.tick` returns what is due to every
listener (telemetry streams, STATUSTEXT, mission progress). The vehicle's sim
time is the protocol's clock, so nothing here reads a clock or a socket.

Every refusal is one ``sitl_mock`` log line and a counter in :attr:`stats`;
nothing a peer sends can raise out of :meth:`receive`.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.geo import ned_from_geo
from sitl_mock.mission import MissionTransfer
from sitl_mock.states import Result, Severity
from sitl_mock.telemetry import BUILDERS, StreamScheduler, autopilot_version
from sitl_mock.values import ItemReached, MissionCurrent, Outcome, Setpoint, StatusText
from sitl_mock.vehicle import Vehicle

__all__ = ["Command", "VehicleProtocol"]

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

    def __init__(self, vehicle: Vehicle, sysid: int, rates_hz: dict[int, float]) -> None:
        self.vehicle = vehicle
        self.sysid = sysid
        self.ap = vehicle.ap
        self.streams = StreamScheduler(rates_hz)
        self.transfer = MissionTransfer(sysid)
        self.stats: Counter[str] = Counter()
        self._last_ignore_log = -math.inf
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
        }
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
        }

    # ------------------------------------------------------------------ entry

    def receive(self, msg: Message) -> list[Message]:
        """Handle one message from a peer; returns the replies for that peer."""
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

    def tick(self) -> list[Message]:
        """Queued events (STATUSTEXT, mission progress) and the streams now due."""
        out: list[Message] = []
        for event in self.vehicle.drain_events():
            if isinstance(event, StatusText):
                out.append(self._statustext(event.severity, event.text))
            elif isinstance(event, ItemReached):
                out.append(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, MissionCurrent):
                out.append(
                    mavlink.MAVLink_mission_current_message(event.seq, len(self.vehicle.mission))
                )
        due = self.streams.due(self.vehicle.now)
        if due:
            snap = self.vehicle.snapshot()
            out.extend(BUILDERS[msg_id](snap, self.ap) for msg_id in due)
        return out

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
            if msg_id in BUILDERS:
                return Outcome(Result.ACCEPTED), [
                    BUILDERS[msg_id](self.vehicle.snapshot(), self.ap)
                ]
            return Outcome(Result.UNSUPPORTED, None), []
        if cmd.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p1) if math.isfinite(p1) else -1
            interval = p2 / 1e6 if p2 > 0 else p2
            if self.streams.set_interval(msg_id, interval, self.vehicle.now):
                return Outcome(Result.ACCEPTED), []
            return Outcome(Result.DENIED, None), []
        if cmd.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p1) if math.isfinite(p1) else -1
            interval = self.streams.interval_s(msg_id)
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
        if not table.set(name, value):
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
        if msg.count == 0 and msg.mission_type == 0:
            self.vehicle.set_mission(())
        return out

    def _on_mission_item(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        out, mission = self.transfer.on_item(msg, src)
        if mission is not None:
            self.vehicle.set_mission(mission)
        return out

    def _on_mission_request_list(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        return self.transfer.on_request_list(msg, src, len(self.vehicle.mission))

    def _on_mission_request(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        return self.transfer.on_request(msg, src, self.vehicle.mission, self.vehicle.mission_seq)

    def _on_mission_clear(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        self.vehicle.set_mission(())
        return [mavlink.MAVLink_mission_ack_message(src[0], src[1], mavlink.MAV_MISSION_ACCEPTED)]

    def _on_mission_set_current(self, msg: Message, src: tuple[int, int]) -> list[Message]:
        if not self.vehicle.set_mission_current(msg.seq):
            log.info("vehicle %d: MISSION_SET_CURRENT %d refused", self.sysid, msg.seq)
        return []


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.rstrip("\x00")

"""Telemetry: pure builders from a :class:`~sitl_mock.vehicle.Snapshot` to MAVLink
messages, and the per-vehicle stream scheduler that SET_MESSAGE_INTERVAL edits.

Rates are in simulated time, like a real SITL running with a speed-up: at
``--speedup 4`` a 10 Hz stream arrives at 40 Hz of wall time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.autopilots import Autopilot
from sitl_mock.states import Mode
from sitl_mock.values import Snapshot

__all__ = ["BUILDERS", "DEFAULT_RATES_HZ", "StreamScheduler", "autopilot_version", "heartbeat"]

Message: TypeAlias = Any
"""A pymavlink message: untyped, its fields depend on the message type."""
Builder = Callable[[Snapshot, Autopilot], Message]

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_GUIDED_MODES = frozenset({Mode.GUIDED, Mode.OFFBOARD, Mode.AUTO, Mode.RTL, Mode.TAKEOFF})


def _ms(s: Snapshot) -> int:
    return int(s.time_s * 1000) & 0xFFFFFFFF


def _deg7(deg: float) -> int:
    return round(deg * 1e7)


def heartbeat(s: Snapshot, ap: Autopilot) -> Message:
    """HEARTBEAT: quadrotor, the flavour's autopilot id, armed/custom-mode flags."""
    base = (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        | (mavlink.MAV_MODE_FLAG_GUIDED_ENABLED if s.mode in _GUIDED_MODES else 0)
        | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
    )
    if not s.motors_ok:
        status = mavlink.MAV_STATE_EMERGENCY
    elif s.armed:
        status = mavlink.MAV_STATE_ACTIVE
    else:
        status = mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, ap.autopilot_id, base, s.custom_mode, status, 3
    )


def global_position_int(s: Snapshot, ap: Autopilot) -> Message:
    """GLOBAL_POSITION_INT: estimated position (AMSL and relative altitude, mm)."""
    hdg = int(math.degrees(s.yaw_rad) % 360.0 * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(
        _ms(s),
        _deg7(s.lat_deg),
        _deg7(s.lon_deg),
        int(s.alt_m * 1000),
        int((s.alt_m - s.home.alt_m) * 1000),
        int(s.vn_m_s * 100),
        int(s.ve_m_s * 100),
        int(s.vd_m_s * 100),
        hdg,
    )


def local_position_ned(s: Snapshot, ap: Autopilot) -> Message:
    """LOCAL_POSITION_NED: metres from the EKF origin (= home)."""
    return mavlink.MAVLink_local_position_ned_message(
        _ms(s), s.est_north_m, s.est_east_m, s.est_down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s
    )


def attitude(s: Snapshot, ap: Autopilot) -> Message:
    """ATTITUDE: tilt from the commanded acceleration, yaw."""
    return mavlink.MAVLink_attitude_message(_ms(s), s.roll_rad, s.pitch_rad, s.yaw_rad, 0, 0, 0)


def sys_status(s: Snapshot, ap: Autopilot) -> Message:
    """SYS_STATUS: sensor health bits and the battery."""
    health = _SENSORS
    if not s.gps_ok:
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if not s.position_ok:
        health &= ~(mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
    if not s.motors_ok:
        health &= ~(
            mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        )
    return mavlink.MAVLink_sys_status_message(
        _SENSORS,
        _SENSORS,
        health,
        100,
        int(s.battery_v * 1000),
        int(s.battery_a * 100),
        round(s.battery_soc * 100),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def battery_status(s: Snapshot, ap: Autopilot) -> Message:
    """BATTERY_STATUS: a 4S LiPo."""
    cell = int(s.battery_v / 4 * 1000)
    return mavlink.MAVLink_battery_status_message(
        0,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        32767,
        [cell] * 4 + [65535] * 6,
        int(s.battery_a * 100),
        -1,
        -1,
        round(s.battery_soc * 100),
    )


def gps_raw_int(s: Snapshot, ap: Autopilot) -> Message:
    """GPS_RAW_INT: a 3D fix with 12 satellites, or no fix after a GPS-loss fault."""
    fix = mavlink.GPS_FIX_TYPE_3D_FIX if s.gps_ok else mavlink.GPS_FIX_TYPE_NO_FIX
    speed = math.hypot(s.vn_m_s, s.ve_m_s)
    cog = int(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360.0 * 100) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        int(s.time_s * 1e6),
        fix,
        _deg7(s.lat_deg),
        _deg7(s.lon_deg),
        int(s.alt_m * 1000),
        80 if s.gps_ok else 9999,
        120 if s.gps_ok else 9999,
        int(speed * 100),
        cog,
        12 if s.gps_ok else 0,
    )


def extended_sys_state(s: Snapshot, ap: Autopilot) -> Message:
    """EXTENDED_SYS_STATE: the landed state."""
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state)
    )


def home_position(s: Snapshot, ap: Autopilot) -> Message:
    """HOME_POSITION: where the vehicle booted (also the local origin)."""
    h = s.home
    return mavlink.MAVLink_home_position_message(
        _deg7(h.lat_deg),
        _deg7(h.lon_deg),
        int(h.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(s.time_s * 1e6),
    )


def mission_current(s: Snapshot, ap: Autopilot) -> Message:
    """MISSION_CURRENT: the item being flown."""
    return mavlink.MAVLink_mission_current_message(s.mission_seq, s.mission_count)


def autopilot_version(s: Snapshot, ap: Autopilot, sysid: int) -> Message:
    """AUTOPILOT_VERSION with the capabilities this mock implements."""
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | (
            mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            if ap.param_bytewise
            else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        )
    )
    return mavlink.MAVLink_autopilot_version_message(
        caps, ap.sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5349544C0000 + sysid
    )


BUILDERS: dict[int, Builder] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
}
"""Streamable message id -> builder; also what REQUEST_MESSAGE can answer."""


def default_rates_hz(position_hz: float) -> dict[int, float]:
    """Default stream rates: position and attitude at ``position_hz``, the rest slower."""
    return {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: position_hz,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: position_hz,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: position_hz,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    }


DEFAULT_RATES_HZ = default_rates_hz(10.0)
"""The stream rates with 10 Hz position telemetry."""


@dataclass(slots=True)
class _Stream:
    interval_s: float
    next_s: float


class StreamScheduler:
    """Which streams are due at a given time; intervals editable per message id."""

    MAX_RATE_HZ = 50.0
    """Requests faster than the physics rate are clamped to it."""

    def __init__(self, rates_hz: dict[int, float]) -> None:
        self._defaults = dict(rates_hz)
        self._streams: dict[int, _Stream] = {}
        for msg_id, hz in rates_hz.items():
            self.set_interval(msg_id, 1.0 / hz if hz > 0 else -1.0, now=0.0)

    def set_interval(self, msg_id: int, interval_s: float, now: float) -> bool:
        """Set a stream's interval: 0 restores the default, negative stops it.

        Returns False for a message this vehicle cannot stream.
        """
        if msg_id not in BUILDERS or not math.isfinite(interval_s):
            return False
        if interval_s == 0.0:
            hz = self._defaults.get(msg_id, 0.0)
            interval_s = 1.0 / hz if hz > 0 else -1.0
        if interval_s < 0.0:
            self._streams.pop(msg_id, None)
            return True
        interval_s = max(interval_s, 1.0 / self.MAX_RATE_HZ)
        self._streams[msg_id] = _Stream(interval_s, now)
        return True

    def interval_s(self, msg_id: int) -> float:
        """Current interval of a stream, -1 if stopped."""
        stream = self._streams.get(msg_id)
        return stream.interval_s if stream else -1.0

    def due(self, now: float) -> list[int]:
        """Message ids due at ``now``; each is rescheduled one interval later."""
        out = []
        for msg_id, stream in self._streams.items():
            if now >= stream.next_s:
                out.append(msg_id)
                stream.next_s += stream.interval_s
                if stream.next_s <= now:
                    stream.next_s = now + stream.interval_s
        return out

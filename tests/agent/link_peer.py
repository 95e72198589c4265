"""A tiny firmware-like MAVLink peer for the link tests: as strict as stock ArduCopter.

It streams nothing but HEARTBEAT until asked (SET_MESSAGE_INTERVAL or
REQUEST_DATA_STREAM), reports lat = lon = 0 and fix type 0 until its fix,
refuses arming with ``PreArm: Need Position Estimate`` until then, can
refuse the interval command, reboot, fall silent, enforce signing, and it
records every frame it received (with the sender's address).
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["Peer", "wait_until"]

HOME = (47.397742, 8.545594)
_GROUP = {
    mav.MAV_DATA_STREAM_POSITION: {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT},
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: {
        mav.MAVLINK_MSG_ID_SYS_STATUS,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_HOME_POSITION,
    },
    mav.MAV_DATA_STREAM_EXTRA3: {
        mav.MAVLINK_MSG_ID_SYSTEM_TIME,
        mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    },
}
_AHRS = mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_GPS


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str = "condition") -> Any:
    """Poll ``pred`` until truthy; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met within {timeout_s} s")
        time.sleep(0.02)


class Peer:
    """One fake autopilot on UDP (sending to ``agent_port``) or on a file descriptor (pty)."""

    def __init__(
        self,
        *,
        sysid: int = 1,
        agent_port: int | None = None,
        fd: int | None = None,
        mav_type: int = mav.MAV_TYPE_QUADROTOR,
        fix_after_s: float = 0.0,
        refuse_interval: bool = False,
        signing_key: bytes | None = None,
        clock_offset_s: float = 0.0,
        hb_hz: float = 5.0,
    ) -> None:
        self.sysid = sysid
        self.mav_type = mav_type
        self.fix_after_s = fix_after_s
        self.refuse_interval = refuse_interval
        self.clock_offset_s = clock_offset_s
        self.hb_period_s = 1.0 / hb_hz
        self.fd = fd
        self.sock: socket.socket | None = None
        self.dest: tuple[str, int] | None = None
        if fd is None:
            assert agent_port is not None
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
            self.dest = ("127.0.0.1", agent_port)
        self.mav = mav.MAVLink(None, sysid, 1)
        self.parser = mav.MAVLink(None, sysid, 1)
        self.parser.robust_parsing = True
        if signing_key is not None:
            for m in (self.mav, self.parser):
                m.signing.secret_key = signing_key
                m.signing.sign_outgoing = True
                m.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
        self.received: list[tuple[float, Any, Any]] = []
        """(time, message, sender address) of every accepted frame."""
        self.rates: dict[int, float] = {}
        self.custom_mode = 0
        self.armed = False
        self.silent = False
        self.fence: list[Any] = []
        """The fence items uploaded (MISSION_ITEM_INT of mission_type FENCE)."""
        self.fence_enabled = False
        self.refuse_fence = False
        self.undo_mode_sets = 0
        """Accept this many DO_SET_MODE and undo each at once (ArduCopter's start-up revert)."""
        self.params: dict[str, float] = {
            "FENCE_TYPE": 7, "FENCE_RADIUS": 300, "FENCE_ALT_MAX": 100, "FENCE_ENABLE": 0
        }  # fmt: skip
        """ArduCopter's fence defaults, read and written by PARAM_REQUEST_READ / PARAM_SET."""
        self.refuse_params: set[str] = set()
        """PARAM_SETs of these are answered with the unchanged value (out of range)."""
        self.late_reads: set[str] = set()
        """A PARAM_SET of these comes after a late answer to an earlier read (the old value)."""
        self._fence_count = 0
        self.ack_to: tuple[int, int] | None = None
        """Address ACKs to this (system, component) instead of the sender (a wrong target)."""
        self.boot_t = time.monotonic()
        self._due: dict[int, float] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The UDP port the peer sends from."""
        assert self.sock is not None
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        """Stop the peer."""
        self._stop.set()
        self._thread.join(timeout=2)
        if self.sock is not None:
            self.sock.close()

    def fixed(self) -> bool:
        """True once the fake GPS and EKF have a position."""
        return time.monotonic() - self.boot_t >= self.fix_after_s

    def reboot(self, *, keep_streams: bool = False) -> None:
        """Restart the boot clock, like a power cycle; forget the requested streams (ArduPilot)
        or keep streaming (PX4 streams by default)."""
        with self._lock:
            if not keep_streams:
                self.rates.clear()
                self._due.clear()
            self.boot_t = time.monotonic() - 0.5
            self.fix_after_s = 0.0

    def kinds(self, since: float = 0.0) -> list[str]:
        """Types of the messages received after ``since``."""
        with self._lock:
            return [m.get_type() for t, m, _ in self.received if t >= since]

    def commands(self, since: float = 0.0) -> list[int]:
        """COMMAND_LONG commands received after ``since``."""
        with self._lock:
            return [
                m.command
                for t, m, _ in self.received
                if t >= since and m.get_type() == "COMMAND_LONG"
            ]

    # -- the loop ------------------------------------------------------------------

    def _write(self, buf: bytes) -> None:
        if self.sock is not None and self.dest is not None:
            self.sock.sendto(buf, self.dest)
        elif self.fd is not None:
            os.write(self.fd, buf)

    def send(self, msg: Any) -> None:
        """Pack and send one message to the agent."""
        if self.mav.signing.secret_key is not None:
            self.mav.signing.timestamp += 1
        self._write(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def _run(self) -> None:
        next_hb = 0.0
        src = self.sock if self.sock is not None else self.fd
        while not self._stop.is_set():
            ready, _, _ = select.select([src], [], [], 0.01)
            if ready:
                if self.sock is not None:
                    data, addr = self.sock.recvfrom(65535)
                else:
                    data, addr = os.read(self.fd or 0, 4096), None
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() != "BAD_DATA":
                        with self._lock:
                            self.received.append((time.monotonic(), msg, addr))
                        self._answer(msg)
            now = time.monotonic()
            if self.silent:
                continue
            if now >= next_hb:
                next_hb = now + self.hb_period_s
                base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                self.send(
                    self.mav.heartbeat_encode(
                        self.mav_type, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.custom_mode, 3
                    )
                )
            with self._lock:
                due = [i for i, t in self._due.items() if t <= now]
                for i in due:
                    self._due[i] = now + 1.0 / self.rates[i]
            for i in due:
                self.send(self._build(i))

    def _answer(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            result = mav.MAV_RESULT_ACCEPTED
            if msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                if self.refuse_interval:
                    result = mav.MAV_RESULT_UNSUPPORTED
                else:
                    self._stream(int(msg.param1), 1e6 / msg.param2)
            elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 == 1 and not self.fixed():
                    self.send(self.mav.statustext_encode(2, b"PreArm: Need Position Estimate"))
                    result = mav.MAV_RESULT_FAILED
                else:
                    self.armed = msg.param1 == 1
            elif msg.command == mav.MAV_CMD_DO_SET_MODE:
                if self.undo_mode_sets > 0:  # accepted, then undone before any heartbeat shows it
                    self.undo_mode_sets -= 1
                else:
                    self.custom_mode = int(msg.param2)
            elif msg.command == mav.MAV_CMD_DO_FENCE_ENABLE:
                self.fence_enabled = msg.param1 == 1
                self.params["FENCE_ENABLE"] = float(self.fence_enabled)
            to = self.ack_to or (msg.get_srcSystem(), msg.get_srcComponent())
            self.send(self.mav.command_ack_encode(msg.command, result, 0, 0, *to))
        elif kind == "MISSION_COUNT" and msg.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            if self.refuse_fence:
                self.send(self.mav.mission_ack_encode(255, 191, mav.MAV_MISSION_DENIED, 1))
                return
            self.fence, self._fence_count = [], msg.count
            self.send(self.mav.mission_request_int_encode(msg.get_srcSystem(), 191, 0, 1))
        elif kind == "MISSION_ITEM_INT" and msg.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            if msg.seq == len(self.fence):
                self.fence.append(msg)
            nxt = len(self.fence)
            if nxt < self._fence_count:
                self.send(self.mav.mission_request_int_encode(msg.get_srcSystem(), 191, nxt, 1))
            else:
                self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), 191, 0, 1))
        elif kind == "MISSION_CLEAR_ALL" and msg.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            self.fence = []
            self.send(self.mav.mission_ack_encode(msg.get_srcSystem(), 191, 0, 1))
        elif kind in ("PARAM_REQUEST_READ", "PARAM_SET") and msg.param_id in self.params:
            if kind == "PARAM_SET" and msg.param_id in self.late_reads:
                old = self.params[msg.param_id]
                pid = msg.param_id.encode()
                self.send(self.mav.param_value_encode(pid, old, mav.MAV_PARAM_TYPE_REAL32, 3, 0))
                time.sleep(0.3)  # the set's own echo comes later
            if kind == "PARAM_SET" and msg.param_id not in self.refuse_params:
                self.params[msg.param_id] = msg.param_value
                self.fence_enabled = self.params["FENCE_ENABLE"] == 1
            value = self.params[msg.param_id]
            pid = msg.param_id.encode()
            self.send(self.mav.param_value_encode(pid, value, mav.MAV_PARAM_TYPE_REAL32, 3, 0))
        elif kind == "SETUP_SIGNING" and msg.target_system == self.sysid:
            for m in (self.mav, self.parser):
                m.signing.secret_key = bytes(msg.secret_key)
                m.signing.sign_outgoing = True
                m.signing.timestamp = msg.initial_timestamp
        elif kind == "REQUEST_DATA_STREAM" and msg.start_stop:
            for i in _GROUP.get(msg.req_stream_id, set()):
                self._stream(i, float(msg.req_message_rate))

    def _stream(self, msg_id: int, hz: float) -> None:
        with self._lock:
            self.rates[msg_id] = hz
            self._due[msg_id] = 0.0

    def _build(self, msg_id: int) -> Any:
        fixed = self.fixed()
        boot_ms = int((time.monotonic() - self.boot_t) * 1000)
        lat, lon = (round(HOME[0] * 1e7), round(HOME[1] * 1e7)) if fixed else (0, 0)
        m = self.mav
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return m.global_position_int_encode(boot_ms, lat, lon, 488000, 0, 0, 0, 0, 0)
        if msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            health = _AHRS if fixed else 0
            return m.sys_status_encode(_AHRS, _AHRS, health, 0, 16000, 0, 90, 0, 0, 0, 0, 0, 0)
        if msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = 3 if fixed else 0
            return m.gps_raw_int_encode(boot_ms * 1000, fix, lat, lon, 488000, 80, 120, 0, 0, 12)
        if msg_id == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            unix = int((time.time() + self.clock_offset_s) * 1e6) if fixed else 0
            return m.system_time_encode(unix, boot_ms)
        if msg_id == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            flags = 0x1F if fixed else mav.EKF_UNINITIALIZED
            return m.ekf_status_report_encode(flags, 0, 0, 0, 0, 0)
        if msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return m.extended_sys_state_encode(0, 1)
        return m.home_position_encode(lat, lon, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)

"""The MAVLink link to one autopilot: pymavlink bytes in and out, nothing more.

A reader thread decodes what the autopilot sends and keeps the latest
:class:`Telemetry`; commands wait for their COMMAND_ACK (retrying, as MAVSDK
does); arming is retried while the autopilot answers "not ready yet" (a real
ArduCopter refuses until its EKF has a position). Flavour conventions live in
:mod:`agent.autopilots`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from agent.autopilots import Autopilot, flavour_for
from agent.errors import LinkError

__all__ = ["MavlinkLink", "Telemetry"]

log = logging.getLogger("tpmp.mavlink")

ONBOARD_COMPUTER = 191
"""Our MAVLink component id: a companion computer."""

HEARTBEAT_TIMEOUT_S = 3.0
"""The link counts as lost when no heartbeat came for this long."""

_POS_VEL = (
    mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """The latest state the autopilot reported."""

    lat: float = math.nan
    lon: float = math.nan
    alt_rel: float = math.nan
    """Metres above home."""
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    armed: bool = False
    custom_mode: int = -1
    battery: float = -1.0
    """Remaining charge, 0..1 (-1 unknown)."""
    position_t: float = 0.0
    heartbeat_t: float = 0.0


class MavlinkLink:
    """One pymavlink connection to one autopilot.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpin:127.0.0.1:14540``.
    sysid : int
        The autopilot's system id; traffic from other systems is ignored.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: outgoing messages are signed.
    clock : callable
        Monotonic clock (injected for tests).
    """

    def __init__(
        self,
        url: str,
        sysid: int,
        *,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url
        self.sysid = sysid
        self.clock = clock
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=sysid, source_component=ONBOARD_COMPUTER, dialect="common"
            )
        except Exception as e:  # pymavlink raises bare OSError/ValueError variants
            raise LinkError(f"cannot open MAVLink link {url}: {e}") from e
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.flavour: Autopilot | None = None
        self._telemetry = Telemetry()
        self._lock = threading.Lock()
        self._acks: dict[int, int] = {}
        self._params: dict[str, float] = {}
        self._cond = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name=f"mavlink-{sysid}", daemon=True)
        self._reader.start()

    # -- reading -------------------------------------------------------------------

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception as e:  # a garbled datagram must not kill the reader
                log.warning("MAVLink read error on %s: %s", self.url, e)
                continue
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            self._on_message(msg)

    def _on_message(self, msg: object) -> None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        now = self.clock()
        with self._cond:
            t = self._telemetry
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:  # type: ignore[attr-defined]
                if self.flavour is None:
                    with contextlib.suppress(ValueError):
                        self.flavour = flavour_for(msg.autopilot)  # type: ignore[attr-defined]
                armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]
                t = replace(t, armed=armed, custom_mode=msg.custom_mode, heartbeat_t=now)  # type: ignore[attr-defined]
            elif kind == "GLOBAL_POSITION_INT":
                t = replace(
                    t,
                    lat=msg.lat / 1e7,  # type: ignore[attr-defined]
                    lon=msg.lon / 1e7,  # type: ignore[attr-defined]
                    alt_rel=msg.relative_alt / 1000.0,  # type: ignore[attr-defined]
                    vn=msg.vx / 100.0,  # type: ignore[attr-defined]
                    ve=msg.vy / 100.0,  # type: ignore[attr-defined]
                    vd=msg.vz / 100.0,  # type: ignore[attr-defined]
                    position_t=now,
                )
            elif kind == "SYS_STATUS":
                rem = msg.battery_remaining  # type: ignore[attr-defined]
                t = replace(t, battery=rem / 100.0 if rem >= 0 else -1.0)
            elif kind == "COMMAND_ACK":
                self._acks[msg.command] = msg.result  # type: ignore[attr-defined]
            elif kind == "PARAM_VALUE":
                self._params[msg.param_id] = msg.param_value  # type: ignore[attr-defined]
            elif kind == "STATUSTEXT":
                log.info("autopilot %d: %s", self.sysid, msg.text)  # type: ignore[attr-defined]
            self._telemetry = t
            self._cond.notify_all()

    @property
    def telemetry(self) -> Telemetry:
        """The latest telemetry (a frozen snapshot)."""
        with self._lock:
            return self._telemetry

    def alive(self) -> bool:
        """True while heartbeats keep coming."""
        return self.clock() - self.telemetry.heartbeat_t < HEARTBEAT_TIMEOUT_S

    def wait_heartbeat(self, timeout_s: float) -> Autopilot:
        """Wait for the autopilot's heartbeat and position; return its flavour."""
        deadline = self.clock() + timeout_s
        with self._cond:
            while self.flavour is None or self._telemetry.position_t == 0.0:
                left = deadline - self.clock()
                if left <= 0:
                    raise LinkError(
                        f"no heartbeat and position from system {self.sysid} on {self.url}"
                    )
                self._cond.wait(min(left, 0.2))
            return self.flavour

    # -- commands ------------------------------------------------------------------

    def command(
        self, command: int, params: Sequence[float], *, timeout_s: float = 3.0, retries: int = 5
    ) -> None:
        """COMMAND_LONG, retried until its ACK; raises LinkError unless ACCEPTED."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        per_try = max(0.3, timeout_s / retries)
        result = None
        for _ in range(retries):
            with self._cond:
                self._acks.pop(command, None)
            self.conn.mav.command_long_send(self.sysid, 1, command, 0, *p)
            result = self._wait_ack(command, per_try)
            if result is not None:
                break
        if result != mav.MAV_RESULT_ACCEPTED:
            name = (
                mav.enums["MAV_CMD"][command].name if command in mav.enums["MAV_CMD"] else command
            )
            why = "no answer" if result is None else mav.enums["MAV_RESULT"][result].name
            raise LinkError(f"{name} refused by system {self.sysid}: {why}")

    def _wait_ack(self, command: int, timeout_s: float) -> int | None:
        deadline = self.clock() + timeout_s
        with self._cond:
            while command not in self._acks:
                left = deadline - self.clock()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))
            return self._acks.pop(command)

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0) -> None:
        """DO_SET_MODE, then wait until the heartbeat shows the mode."""
        assert self.flavour is not None
        self.command(mav.MAV_CMD_DO_SET_MODE, self.flavour.set_mode_params(custom_mode))
        self._wait_for(lambda t: t.custom_mode == custom_mode, timeout_s, f"mode {custom_mode}")

    def arm(self, timeout_s: float) -> None:
        """Arm, retrying once a second while the autopilot refuses (EKF not ready)."""
        deadline = self.clock() + timeout_s
        while True:
            try:
                self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), timeout_s=2.0, retries=3)
                break
            except LinkError as e:
                if self.clock() > deadline:
                    raise LinkError(f"could not arm within {timeout_s:g} s: {e}") from None
                time.sleep(1.0)
        self._wait_for(lambda t: t.armed, 5.0, "armed")

    def set_param(self, name: str, value: float, *, timeout_s: float = 3.0) -> None:
        """PARAM_SET, waiting for the PARAM_VALUE echo."""
        for _ in range(3):
            with self._cond:
                self._params.pop(name, None)
            self.conn.mav.param_set_send(
                self.sysid, 1, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32
            )
            deadline = self.clock() + timeout_s / 3
            with self._cond:
                while name not in self._params and self.clock() < deadline:
                    self._cond.wait(0.1)
                if name in self._params:
                    return
        raise LinkError(f"parameter {name} was not echoed by system {self.sysid}")

    def set_message_interval(self, message_id: int, hz: float) -> None:
        """Ask for a telemetry stream at ``hz``."""
        self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / hz))

    def wait_altitude(self, alt_m: float, timeout_s: float) -> None:
        """Wait until the vehicle is within 1 m (or 5 %) of ``alt_m`` above home."""
        tol = max(1.0, 0.05 * alt_m)
        self._wait_for(lambda t: abs(t.alt_rel - alt_m) <= tol, timeout_s, f"altitude {alt_m:g} m")

    def _wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, what: str) -> None:
        deadline = self.clock() + timeout_s
        with self._cond:
            while not pred(self._telemetry):
                left = deadline - self.clock()
                if left <= 0:
                    raise LinkError(
                        f"system {self.sysid} did not reach {what} within {timeout_s:g} s"
                    )
                self._cond.wait(min(left, 0.1))

    def setpoint(
        self, lat: float, lon: float, alt_rel: float, vn: float, ve: float, vd: float
    ) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: position with velocity feed-forward."""
        self.conn.mav.set_position_target_global_int_send(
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
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def close(self) -> None:
        """Stop the reader and close the socket."""
        self._stop.set()
        self._reader.join(timeout=1.0)
        with contextlib.suppress(Exception):
            self.conn.close()

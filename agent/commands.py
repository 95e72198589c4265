"""The command and parameter microservices of the link, as a mixin of :class:`MavlinkLink`.

Commands are COMMAND_LONG retried until the COMMAND_ACK that matches their
command *and* is addressed to us (the reader files those in ``_acks``);
parameters wait for their PARAM_VALUE echo, which must show the value set (an
autopilot that refuses a value echoes the old one), and integers travel the
flavour's way (PX4 packs them bytewise into the float, ArduPilot casts them);
arming is retried while the
autopilot refuses (a real ArduCopter does until its EKF has a position),
saying why from the autopilot's latest STATUSTEXT.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.errors import LinkError
from agent.telemetry import Telemetry

if TYPE_CHECKING:
    from agent.autopilots import Autopilot

__all__ = ["Microservices"]

log = logging.getLogger("tpmp.mavlink")

_INT_FORMATS = {
    mav.MAV_PARAM_TYPE_UINT8: "<B", mav.MAV_PARAM_TYPE_INT8: "<b",
    mav.MAV_PARAM_TYPE_UINT16: "<H", mav.MAV_PARAM_TYPE_INT16: "<h",
    mav.MAV_PARAM_TYPE_UINT32: "<I", mav.MAV_PARAM_TYPE_INT32: "<i",
}  # fmt: skip
"""struct formats of the integer MAV_PARAM_TYPEs (bytewise encoding, little-endian)."""


def decode_param(wire: float, param_type: int, *, bytewise: bool) -> float:
    """The value a PARAM_VALUE's ``param_value`` stands for.

    ``bytewise`` (PX4): an integer's bytes are the float's first bytes, so an
    INT32 2 arrives as 2.8e-45; otherwise (ArduPilot) the float is the value.
    """
    fmt = _INT_FORMATS.get(param_type)
    if not bytewise or fmt is None:
        return float(wire)
    raw = struct.pack("<f", wire)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


def _same(echoed: float, value: float) -> bool:
    """Whether an echoed parameter is the value set (float32 on the wire)."""
    return math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6)


def encode_param(value: float, param_type: int, *, bytewise: bool) -> float:
    """The ``param_value`` that sets ``value`` (the inverse of :func:`decode_param`).

    Raises LinkError for an integer parameter given a fraction or a value its type cannot hold.
    """
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not (math.isfinite(value) and float(value).is_integer()):
        raise LinkError(f"integer parameter value {value!r} is not a whole number")
    if not bytewise:
        return float(value)
    try:
        raw = struct.pack(fmt, int(value))
    except struct.error as e:
        raise LinkError(f"parameter value {value!r} does not fit its type: {e}") from None
    return float(struct.unpack("<f", raw.ljust(4, b"\0"))[0])


class Microservices:
    """Commands, modes, arming and parameters over a link that provides the attributes below."""

    sysid: int
    mav: Any
    flavour: Autopilot | None
    released: bool
    clock: Callable[[], float]
    statustexts: deque[tuple[float, int, str]]
    _telemetry: Telemetry
    _acks: dict[int, int]
    _params: dict[str, tuple[float, int]]
    _cond: threading.Condition
    _closed: threading.Event
    send: Callable[[Any], None]
    """Pack, sign and send one message (the link's method)."""

    def wait_for(self, pred: Callable[[Telemetry], bool], timeout_s: float, what: str) -> None:
        """Block until ``pred(telemetry)``; LinkError naming ``what`` after ``timeout_s``."""
        deadline = self.clock() + timeout_s
        with self._cond:
            while not pred(self._telemetry):
                left = deadline - self.clock()
                if left <= 0:
                    raise LinkError(
                        f"system {self.sysid} did not reach {what} within {timeout_s:g} s"
                    )
                self._cond.wait(min(left, 0.1))

    # -- commands ------------------------------------------------------------------

    def command(
        self, command: int, params: Sequence[float], *, timeout_s: float = 3.0, retries: int = 5
    ) -> None:
        """COMMAND_LONG, retried until its ACK; raises LinkError unless ACCEPTED."""
        if self.released:
            raise LinkError(f"system {self.sysid} was taken over: no more commands")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        per_try = max(0.3, timeout_s / retries)
        result = None
        for attempt in range(retries):
            with self._cond:
                self._acks.pop(command, None)
            self.send(self.mav.command_long_encode(self.sysid, 1, command, attempt, *p))
            result = self._wait_ack(command, per_try)
            if result is not None:
                break
        if result != mav.MAV_RESULT_ACCEPTED:
            names = mav.enums["MAV_CMD"]
            name = names[command].name if command in names else str(command)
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

    def set_mode(self, custom_mode: int, timeout_s: float = 5.0, *, again_s: float = 3.0) -> None:
        """DO_SET_MODE, then wait until the heartbeat shows the mode.

        While the vehicle is disarmed the command is sent again every
        ``again_s`` until the mode shows: ArduCopter, once initialised after
        boot, switches to its start-up mode by itself and undoes a GUIDED it
        has just accepted (``FIELD-NOTES.md``). Armed, it is sent once: a mode
        that does not show may be the operator's, and the operator wins.
        """
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: no heartbeat yet")
        params = self.flavour.set_mode_params(custom_mode)
        deadline = self.clock() + timeout_s
        while True:
            self.command(mav.MAV_CMD_DO_SET_MODE, params)
            left = deadline - self.clock()
            wait = min(left, again_s) if not self._telemetry.armed else left
            try:
                self.wait_for(lambda t: t.custom_mode == custom_mode, max(0.0, wait), "")
                return
            except LinkError:
                if self.clock() >= deadline or self._telemetry.armed:
                    raise LinkError(
                        f"system {self.sysid} did not reach mode {custom_mode} "
                        f"within {timeout_s:g} s"
                    ) from None

    def last_statustext(self, since: float) -> str | None:
        """The most recent STATUSTEXT received after ``since`` (the reason for a refusal)."""
        with self._cond:
            texts = [text for t, _, text in self.statustexts if t >= since]
        return texts[-1] if texts else None

    def arm(
        self,
        timeout_s: float,
        *,
        progress_s: float = 5.0,
        before_try: Callable[[], None] | None = None,
    ) -> None:
        """Arm, retrying while the autopilot refuses (EKF not ready); progress lines say why."""
        deadline = self.clock() + timeout_s
        last_report = -1e9
        while True:
            since = self.clock()
            try:
                if before_try is not None:
                    before_try()
                self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), timeout_s=2.0, retries=3)
                break
            except LinkError as e:
                if self.released:
                    raise
                reason = self.last_statustext(since - 0.5) or str(e)
                if self.clock() > deadline:
                    raise LinkError(f"could not arm within {timeout_s:g} s: {reason}") from None
                if self.clock() - last_report >= progress_s:
                    last_report = self.clock()
                    log.info("system %d: arming refused: %s, retrying", self.sysid, reason)
                self._closed.wait(1.0)
        self.wait_for(lambda t: t.armed, 5.0, "armed")

    def wait_altitude(self, alt_m: float, timeout_s: float) -> None:
        """Wait until the vehicle is within 1 m (or 5 %) of ``alt_m`` above home."""
        tol = max(1.0, 0.05 * alt_m)
        self.wait_for(lambda t: abs(t.alt_rel - alt_m) <= tol, timeout_s, f"altitude {alt_m:g} m")

    def get_param(self, name: str, *, timeout_s: float = 3.0) -> float:
        """PARAM_REQUEST_READ; the value, or LinkError if the autopilot does not answer."""
        return self._read_param(name, timeout_s)[0]

    def set_param(self, name: str, value: float, *, timeout_s: float = 3.0) -> None:
        """PARAM_SET in the parameter's own type, waiting for the echo of ``value``.

        The type comes from a read (done first if there was none). LinkError if
        there is no echo, or the echo shows another value (the autopilot refused it).
        """
        with self._cond:
            known = self._params.get(name)
        param_type = known[1] if known is not None else self._read_param(name, timeout_s)[1]
        wire = encode_param(value, param_type, bytewise=self._bytewise())
        msg = self.mav.param_set_encode(self.sysid, 1, name.encode(), wire, param_type)
        echoed, _ = self._param(name, timeout_s, msg, want=value)
        if not _same(echoed, value):
            raise LinkError(f"system {self.sysid} refused {name} = {value:g} (it stays {echoed:g})")

    def _read_param(self, name: str, timeout_s: float) -> tuple[float, int]:
        """PARAM_REQUEST_READ of ``name``: (decoded value, param_type)."""
        msg = self.mav.param_request_read_encode(self.sysid, 1, name.encode(), -1)
        return self._param(name, timeout_s, msg)

    def _bytewise(self) -> bool:
        return self.flavour is not None and self.flavour.param_bytewise

    def _param(
        self, name: str, timeout_s: float, msg: Any, want: float | None = None
    ) -> tuple[float, int]:
        """Send ``msg`` until a PARAM_VALUE of ``name`` comes: (decoded value, param_type).

        With ``want`` (a set), an echo of another value is waited past until the time is
        up: on a slow link it may be the late answer to an earlier read, not a refusal.
        The last echo seen is returned then (a refusal: the firmware echoes the old value).
        """
        last: tuple[float, int] | None = None
        for _ in range(3):
            with self._cond:
                self._params.pop(name, None)
            self.send(msg)
            deadline = self.clock() + timeout_s / 3
            with self._cond:
                taken: tuple[float, int] | None = None
                while self.clock() < deadline:
                    echo = self._params.get(name)
                    if echo is not None and echo is not taken:  # a PARAM_VALUE since
                        taken, (wire, param_type) = echo, echo
                        last = decode_param(wire, param_type, bytewise=self._bytewise()), param_type
                        if want is None or _same(last[0], want):
                            return last
                    self._cond.wait(0.1)
        if last is not None:
            return last
        raise LinkError(f"parameter {name} was not echoed by system {self.sysid}")

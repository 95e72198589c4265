"""What differs between ArduCopter and PX4, as two small classes behind one base.

The flight layer asks the flavour how to take off, which mode follows
position setpoints and how modes are numbered; it never branches on a name.
Learned from the autopilot's HEARTBEAT (``autopilot`` field).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.errors import LinkError

if TYPE_CHECKING:
    from agent.mavlink_link import MavlinkLink

__all__ = ["ArduPilot", "Autopilot", "Px4", "ardupilot_fence_type", "flavour_for"]

log = logging.getLogger("tpmp.mavlink")

_PX4_AUTO = 4

FENCE_MARGIN_M = 10.0
"""ArduPilot's ceiling / circle fence is kept only with this much room to spare."""
_FENCE_ALT, _FENCE_CIRCLE, _FENCE_POLYGON = 1, 2, 4


def ardupilot_fence_type(alt_m: float, reach_m: float, alt_max_m: float, radius_m: float) -> int:
    """FENCE_TYPE bits for flying at ``alt_m`` inside an area reaching ``reach_m`` from home.

    Always the polygon (bit 4, the operating area). The ceiling (bit 1) only
    while the flight altitude stays :data:`FENCE_MARGIN_M` below FENCE_ALT_MAX
    (a ceiling above us is a free safety net, one at our altitude a false
    breach); the circle (bit 2) only if the whole area lies that far inside
    FENCE_RADIUS.
    """
    bits = _FENCE_POLYGON
    if alt_m < alt_max_m - FENCE_MARGIN_M:
        bits |= _FENCE_ALT
    if reach_m < radius_m - FENCE_MARGIN_M:
        bits |= _FENCE_CIRCLE
    return bits


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Autopilot:
    """One firmware's conventions."""

    name: ClassVar[str]
    setpoint_mode: ClassVar[int]
    """custom_mode that follows SET_POSITION_TARGET_* (GUIDED / OFFBOARD)."""
    mode_names: ClassVar[dict[int, str]]
    failsafe_modes: ClassVar[frozenset[int]]
    """Modes the autopilot's own failsafes switch to (RTL, LAND): a take-over by ``failsafe``."""
    estimator_msg: ClassVar[int | None]
    """The firmware's estimator report, requested to tell when the EKF is ready."""
    param_bytewise: ClassVar[bool] = False
    """Integer parameters packed bytewise into PARAM_VALUE's float (PX4), not cast (ArduPilot)."""
    params_changed: ClassVar[tuple[str, ...]] = ()
    """Parameters this flavour sets (read first, restored when the agent is done); the live
    flight tests check that the guard saved exactly these."""
    setpoint_timeout_param: ClassVar[str]
    """The parameter bounding how long the vehicle follows a setpoint stream that stopped."""

    def mode_name(self, custom_mode: int) -> str:
        """Human name of a heartbeat's custom_mode."""
        return self.mode_names.get(custom_mode, f"mode {custom_mode}")

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """DO_SET_MODE params 1-3 for ``custom_mode``."""
        return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0)

    def takeoff(self, link: MavlinkLink, alt_m: float, timeout_s: float) -> None:
        """Arm and climb to ``alt_m`` above home; raises LinkError on failure."""
        raise NotImplementedError

    def takeoff_modes(self) -> frozenset[int]:
        """Modes the vehicle passes through on the agent's take-off (all the agent's doing)."""
        return frozenset({self.setpoint_mode})

    def enter_setpoint_mode(self, link: MavlinkLink, timeout_s: float) -> None:
        """Switch to the mode that follows setpoints (the stream must already run)."""
        link.set_mode(self.setpoint_mode, timeout_s)

    def allow_speed(self, link: MavlinkLink, speed: float) -> None:
        """Let the setpoint mode fly at least ``speed`` m/s horizontally."""
        raise NotImplementedError

    def bound_setpoint_loss(self, link: MavlinkLink, timeout_s: float) -> None:
        """Make the vehicle stop following its last setpoint ``timeout_s`` after the stream stops.

        Without it a vehicle whose companion link fails mid-leg flies on for the
        firmware's default (3 s on ArduCopter) while the swarm already brakes.
        The parameter goes through :class:`~agent.params.ParamGuard` (restored
        when the agent is done); it is only ever lowered. An autopilot without
        the parameter (old firmware) is flown as it is, with a warning.
        """
        name = self.setpoint_timeout_param
        try:
            before = link.get_param(name)
            if before > timeout_s:
                link.params.set(name, timeout_s)
                log.info("%s lowered from %g to %.2f s (restored when the agent is done)",
                         name, before, timeout_s)  # fmt: skip
        except LinkError as e:
            log.warning("%s not lowered to %.2f s (%s): a link gap mid-leg may stretch edges",
                        name, timeout_s, e)  # fmt: skip

    def enable_fence(self, link: MavlinkLink, alt_m: float, reach_m: float) -> None:
        """Turn the uploaded fence on (its breach action is the autopilot's failsafe).

        ``alt_m`` is the flight altitude above home, ``reach_m`` the farthest
        operating-area vertex from home: the firmware's other fences must not
        send home a vehicle that is inside the area.
        """
        raise NotImplementedError

    def disable_fence(self, link: MavlinkLink) -> None:
        """Turn the fence off again before it is removed."""
        raise NotImplementedError


class ArduPilot(Autopilot):
    """ArduCopter: GUIDED follows targets; NAV_TAKEOFF takes a relative altitude in GUIDED."""

    name = "ardupilot"
    setpoint_mode = 4
    mode_names: ClassVar[dict[int, str]] = {
        0: "STABILIZE",
        2: "ALT_HOLD",
        3: "AUTO",
        4: "GUIDED",
        5: "LOITER",
        6: "RTL",
        9: "LAND",
        16: "POSHOLD",
        17: "BRAKE",
        21: "SMART_RTL",
    }
    rtl_mode = 6
    land_mode = 9
    failsafe_modes = frozenset({6, 9, 17, 21})  # RTL, LAND, BRAKE, SMART_RTL
    estimator_msg = mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT
    setpoint_timeout_param = "GUID_TIMEOUT"  # then it drops the velocity and brakes
    params_changed = ("GUID_TIMEOUT", "FENCE_TYPE", "FENCE_ENABLE")

    def takeoff(self, link: MavlinkLink, alt_m: float, timeout_s: float) -> None:
        """GUIDED, arm (retrying while the EKF settles), NAV_TAKEOFF with param7 = altitude."""
        link.set_mode(self.setpoint_mode, timeout_s)

        def guided_again() -> None:  # the firmware reverts to its start-up mode once after boot
            if link.telemetry.custom_mode != self.setpoint_mode:
                link.set_mode(self.setpoint_mode, timeout_s)

        link.arm(timeout_s, before_try=guided_again)
        link.command(mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt_m), timeout_s=5.0)
        link.wait_altitude(alt_m, timeout_s)

    def allow_speed(self, link: MavlinkLink, speed: float) -> None:
        """DO_CHANGE_SPEED in GUIDED, after the first target (which resets it)."""
        link.command(mav.MAV_CMD_DO_CHANGE_SPEED, (1, speed, -1, 0))

    def enable_fence(self, link: MavlinkLink, alt_m: float, reach_m: float) -> None:
        """FENCE_TYPE (polygon, and only the other fences that cannot bite), then DO_FENCE_ENABLE 1.

        ArduCopter's default FENCE_TYPE 7 adds a circle (FENCE_RADIUS, 300 m) and
        a ceiling (FENCE_ALT_MAX, 100 m): a vehicle inside a larger area would be
        sent home. See :func:`ardupilot_fence_type`; the owner's FENCE_TYPE and
        FENCE_ENABLE come back once the fence is off and cleared
        (:meth:`~agent.params.ParamGuard.restore_fence`).
        """
        radius = link.get_param("FENCE_RADIUS")
        alt_max = link.get_param("FENCE_ALT_MAX")
        fence_type = ardupilot_fence_type(alt_m, reach_m, alt_max, radius)
        link.params.set("FENCE_TYPE", fence_type, fence=True)
        link.params.remember("FENCE_ENABLE", fence=True)  # DO_FENCE_ENABLE sets it
        link.command(mav.MAV_CMD_DO_FENCE_ENABLE, (1,))

    def disable_fence(self, link: MavlinkLink) -> None:
        """DO_FENCE_ENABLE 0."""
        link.command(mav.MAV_CMD_DO_FENCE_ENABLE, (0,))


class Px4(Autopilot):
    """PX4: OFFBOARD follows targets; takeoff altitude comes from MIS_TAKEOFF_ALT."""

    name = "px4"
    setpoint_mode = _px4(6)
    mode_names: ClassVar[dict[int, str]] = {
        _px4(1): "MANUAL",
        _px4(2): "ALTCTL",
        _px4(3): "POSCTL",
        _px4(_PX4_AUTO, 1): "READY",
        _px4(_PX4_AUTO, 2): "TAKEOFF",
        _px4(_PX4_AUTO, 3): "HOLD",
        _px4(_PX4_AUTO, 4): "MISSION",
        _px4(_PX4_AUTO, 5): "RTL",
        _px4(_PX4_AUTO, 6): "LAND",
        _px4(6): "OFFBOARD",
        _px4(7): "STABILIZED",
    }
    failsafe_modes = frozenset({_px4(_PX4_AUTO, 5), _px4(_PX4_AUTO, 6)})
    estimator_msg = mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    setpoint_timeout_param = "COM_OF_LOSS_T"  # then its offboard-loss failsafe (a take-over)
    params_changed = ("MIS_TAKEOFF_ALT", "MPC_XY_VEL_MAX", "GF_ACTION", "COM_OF_LOSS_T")
    param_bytewise = True

    def takeoff_modes(self) -> frozenset[int]:
        """NAV_TAKEOFF goes through AUTO.TAKEOFF to AUTO.LOITER (HOLD) by itself."""
        return frozenset({self.setpoint_mode, _px4(_PX4_AUTO, 2), _px4(_PX4_AUTO, 3)})

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """PX4 splits custom_mode into main mode (param2) and sub mode (param3)."""
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))

    def takeoff(self, link: MavlinkLink, alt_m: float, timeout_s: float) -> None:
        """MIS_TAKEOFF_ALT by PARAM_SET, arm, NAV_TAKEOFF with NaN (use the parameter)."""
        link.params.set("MIS_TAKEOFF_ALT", alt_m, timeout_s=5.0)
        link.arm(timeout_s)
        nan = float("nan")
        link.command(mav.MAV_CMD_NAV_TAKEOFF, (nan, 0, 0, nan, nan, nan, nan), timeout_s=5.0)
        link.wait_altitude(alt_m, timeout_s)

    def allow_speed(self, link: MavlinkLink, speed: float) -> None:
        """OFFBOARD is capped by MPC_XY_VEL_MAX (DO_CHANGE_SPEED is refused there)."""
        link.params.set("MPC_XY_VEL_MAX", speed)

    def enable_fence(self, link: MavlinkLink, alt_m: float, reach_m: float) -> None:
        """GF_ACTION 3: return on a breach (the owner's value comes back once it is cleared)."""
        link.params.set("GF_ACTION", 3, fence=True)

    def disable_fence(self, link: MavlinkLink) -> None:
        """Nothing to do: PX4 has no switch; clearing the polygon disables it."""


def flavour_for(autopilot: int) -> Autopilot:
    """The flavour of a HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT)."""
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot()
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        return Px4()
    raise ValueError(f"unsupported autopilot type {autopilot}")

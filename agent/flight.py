"""The flight layer: connect, launch, then stream the common schedule; hand over when taken.

After start-up a pump (:class:`~agent.pump.Pump`, off the agent's loop: the
link's own, or a host's setpoint pump) calls :meth:`Flight.stream` at ``setpoint_hz``: it sends
SET_POSITION_TARGET_GLOBAL_INT with the position the current leg puts this
UAV at *now* and the leg's velocity as feed-forward.
Every UAV of a plan evaluates the same ``s(t)``, so the swarm keeps the
topology however the autopilots accelerate (Theorem 4 holds for any common
``s``). A hold streams the braking point with zero velocity. The stream is
guarded: a bad leg value is logged and the UAV holds where it is.

Start-up comes in two halves, so that nothing takes off by surprise:
:meth:`Flight.connect` waits for the heartbeat (refusing anything but a
copter), the telemetry it asked for and a real fix, with progress lines;
:meth:`Flight.launch` arms (retrying while the autopilot refuses, saying
why), takes off the flavour's way (:mod:`agent.autopilots`), starts the
setpoint stream, switches to GUIDED/OFFBOARD, raises the speed limit (after
the first target: ArduCopter resets it on the first target after takeoff)
and flies to the formation position. :meth:`Flight.startup` does both.

From take-off on, a :class:`~agent.takeover.TakeoverWatch` sees every
report: once the operator or a failsafe has the vehicle, the setpoints stop
at once, the link refuses further commands, and :meth:`taken_over` says why.
The agent never switches the mode back.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import SETPOINT_LOSS_MARGIN_S, SwarmConfig
from agent.errors import LinkError
from agent.fence import install_fence, remove_fence
from agent.geo import to_geo, to_local
from agent.mavlink_link import MavlinkLink
from agent.preflight import connect_status
from agent.protocol import Leg
from agent.pump import Job, Pump
from agent.takeover import TakeoverWatch
from planner import Point
from planner.ulmc import Profile

__all__ = ["Flight"]

log = logging.getLogger("tpmp.flight")

AFTER_GAP_S = 5.0
"""A change seen this soon after the autopilot was silent or rebooted is the autopilot's."""

SPEED_HEADROOM = 1.5
"""The autopilot's speed limit is set this far above v_max, so tracking is never capped."""


class Flight:
    """Flies one UAV through its link."""

    def __init__(
        self,
        cfg: SwarmConfig,
        me: int,
        link: MavlinkLink,
        *,
        clock: Callable[[], float] = time.time,
        join: bool = False,
        pump: Pump | None = None,
    ) -> None:
        self.cfg = cfg
        self.me = me
        self.join = join
        self.pump = pump if pump is not None else link.pump
        """What streams the setpoints: a host's setpoint pump, or the link's own."""
        """Joining a running swarm: after take-off it waits where it is, not at its configured
        spot (the swarm may be far from there; the protocol flies it to the rendezvous)."""
        self.link = link
        self.clock = clock
        self.alt_m = cfg.altitude_of(me)
        self.leg: Leg | None = None
        self.hold_at: Point | None = None
        self.streaming = False
        self.connected = threading.Event()
        """Set once heartbeat, telemetry and a fix are in (:meth:`connect`)."""
        self.ready = threading.Event()
        """Set once in formation (:meth:`launch`)."""
        self.failed: str | None = None
        self.watch: TakeoverWatch | None = None
        self.fence: str = "not uploaded"
        """The geofence's state: ``enabled``, or why not (a refusal is never fatal)."""
        self._halt = threading.Event()
        self._released = False
        self._fault_lock = threading.Lock()
        self._stream_fault: tuple[str, int] | None = None
        """The first setpoint failure not yet reported, and how many since (the stream's)."""
        self._streamer: Job | None = None
        self._local: tuple[float, float, Point] | None = None
        link.add_listener(self._on_message)

    # -- the setpoint stream -----------------------------------------------------------

    def _pulse(self) -> None:
        """One setpoint, on the pump's thread (never the loop's: planning never starves it)."""
        if self._halt.is_set():  # (closed while the launch started the stream)
            if self._streamer is not None:
                self.pump.cancel(self._streamer)
            return
        try:
            if self.link.alive():
                self.stream(self.clock())
        except Exception as e:  # a bad leg value must not end the stream: hold instead
            log.error("UAV %d: setpoint failed (%r); holding where it is", self.me, e)
            self.leg, self.hold_at = None, self.local()
            with self._fault_lock:
                first, n = self._stream_fault or (f"{type(e).__name__}: {e}", 0)
                self._stream_fault = (first, n + 1)

    def start_stream(self) -> None:
        """Stream setpoints from now on, at ``setpoint_hz`` on the link's pump (idempotent)."""
        self.streaming = True
        if self._streamer is None and not self._halt.is_set():
            period, name = 1.0 / self.cfg.timing.setpoint_hz, f"setpoints of UAV {self.me}"
            self._streamer = self.pump.every(period, self._pulse, name)

    @property
    def stream_alive(self) -> bool:
        """Whether the setpoint stream runs (started, not closed, its pump alive)."""
        return self._streamer is not None and not self._halt.is_set() and self.pump.alive

    def stream_fault(self) -> tuple[str, int] | None:
        """The first setpoint failure since the last call and how many there were, or None:
        the loop publishes it as an event (the pump can only log)."""
        with self._fault_lock:
            fault, self._stream_fault = self._stream_fault, None
        return fault

    def stream(self, now: float) -> None:
        """Send the setpoint for ``now`` (the pump calls it at ``setpoint_hz``)."""
        if not self.streaming or self._released:
            return
        if self.leg is not None:
            (x, y), (vx, vy) = self.leg.setpoint(now)
        elif self.hold_at is not None:
            (x, y), (vx, vy) = self.hold_at, (0.0, 0.0)
        else:
            return
        if not all(math.isfinite(v) for v in (x, y, vx, vy)):
            raise ValueError(f"non-finite setpoint {(x, y)} at {(vx, vy)} m/s")
        lat, lon = to_geo(self.cfg.origin, x, y)
        self.link.setpoint(lat, lon, self.alt_m, vy, vx, 0.0)

    # -- operator authority ------------------------------------------------------------

    def _on_message(self, msg: Any, now: float) -> None:
        """Reader-thread hook: show every report to the take-over watch."""
        w = self.watch
        if w is None or w.reason is not None:
            return
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            reason = w.statustext(msg.severity, msg.text)
        elif kind in ("HEARTBEAT", "GLOBAL_POSITION_INT"):
            after_gap = now - self.link.last_gap_t < AFTER_GAP_S
            reason = w.observe(self.link.telemetry, after_gap=after_gap)
        else:
            return
        if reason is not None:
            self.streaming = False
            self.link.release()
            log.warning(
                "UAV %d taken over (%s: %s): the agent stops commanding it",
                self.me,
                reason,
                w.detail,
            )

    def taken_over(self) -> str | None:
        """Why the vehicle is no longer the agent's (``operator``, ``failsafe``, ``disarmed``,
        ``altitude_loss``), or None while it is."""
        return self.watch.reason if self.watch is not None else None

    def release(self) -> None:
        """Stop every setpoint and command for good; put changed parameters back."""
        self._released = True
        self.streaming = False
        self.leg = None
        self.link.release()
        threading.Thread(target=self.link.params.restore, name="param-restore", daemon=True).start()

    def in_setpoint_mode(self) -> bool:
        """True while the autopilot reports the mode that follows our setpoints."""
        fl = self.link.flavour
        return fl is not None and self.link.telemetry.custom_mode == fl.setpoint_mode

    def clock_ok(self) -> tuple[bool, str]:
        """Whether our clock agrees with the autopilot's GPS time well enough to depart."""
        off = self.link.clock_offset_s
        limit = self.cfg.link.clock_limit_s
        if off is None:
            return True, "the autopilot reports no GPS time (SYSTEM_TIME); clock not checked"
        if abs(off) > limit:
            return False, (
                f"this computer's clock is {off:+.2f} s off the autopilot's GPS time "
                f"(limit {limit:g} s): synchronise it (chrony) before departing"
            )
        return True, f"clock within {abs(off):.3f} s of the autopilot's GPS time"

    def local(self) -> Point | None:
        """Own position in local metres, or None before the first fix."""
        t = self.link.telemetry
        if math.isnan(t.lat):
            return None
        return self._to_local(t.lat, t.lon)

    def _to_local(self, lat: float, lon: float) -> Point:
        """:func:`to_local` of the latest report, once per report (the loop asks every tick)."""
        cached = self._local
        if cached is None or cached[0] != lat or cached[1] != lon:
            cached = self._local = (lat, lon, to_local(self.cfg.origin, lat, lon))
        return cached[2]

    def fix(self) -> tuple[Point, Point, float] | None:
        """Own position (local metres), velocity (m/s, ENU) and when the autopilot reported
        them (on :attr:`clock`), from one report; None before the first fix.

        The time is the report's arrival, which is what a neighbour must
        compare with its plan of this UAV (a state stamped when it is
        published carries a position up to one telemetry period older).
        """
        t = self.link.telemetry
        if math.isnan(t.lat):
            return None
        age = max(0.0, self.link.clock() - t.position_t)
        v = (t.ve, t.vn) if math.isfinite(t.ve + t.vn) else (0.0, 0.0)
        return self._to_local(t.lat, t.lon), v, self.clock() - age

    # -- start-up ----------------------------------------------------------------------

    def startup(self, timeout_s: float = 180.0) -> None:
        """:meth:`connect`, then :meth:`launch`; sets :attr:`ready` or :attr:`failed`."""
        self.connect()
        if self.failed is None:
            self.launch(timeout_s)

    def connect(self) -> None:
        """Wait for heartbeat, telemetry and fix with progress lines; sets :attr:`connected`."""
        lc = self.cfg.link
        start = self.link.clock()
        next_report = start + min(lc.progress_s, 1.0)
        try:
            while (status := connect_status(self.link)) is not None:
                now = self.link.clock()
                if now - start >= lc.startup_timeout_s:
                    raise LinkError(f"{status} (gave up after {lc.startup_timeout_s:g} s)")
                if now >= next_report:
                    next_report = now + lc.progress_s
                    log.info("UAV %d: %s", self.me, status)
                if self._halt.wait(0.1):
                    raise LinkError("stopped while connecting")
        except LinkError as e:
            self.failed = str(e)
            log.error("UAV %d: start-up failed: %s", self.me, e)
            return
        fl = self.link.flavour
        assert fl is not None
        self.watch = TakeoverWatch(fl, self.alt_m, lc.altitude_loss_m)
        log.info(
            "UAV %d: %s autopilot, system %d, position fixed; %s",
            self.me,
            fl.name,
            self.link.sysid,
            self.clock_ok()[1],
        )
        if self.cfg.link.fence:
            self._install_fence()
        self.connected.set()

    def _install_fence(self) -> None:
        """Upload the operating area as the autopilot's fence and enable it; log a refusal."""
        area = [to_geo(self.cfg.origin, x, y) for x, y in self.cfg.area]
        home = self.local()  # connected: the position is fixed; home is where we start
        hx, hy = (0.0, 0.0) if home is None else home
        reach_m = max(math.hypot(x - hx, y - hy) for x, y in self.cfg.area)
        self.fence = install_fence(self.link, area, alt_m=self.alt_m, reach_m=reach_m)
        if self.fence == "enabled":
            log.info("UAV %d: operating area uploaded as the autopilot's geofence", self.me)
        else:
            log.error("UAV %d: geofence not installed (flying on without it): %s", self.me,
                      self.fence)  # fmt: skip

    def _remove_fence(self) -> None:
        """Disable and clear our fence, once the vehicle is on the ground and still ours.

        Its parameters come back only after that (:func:`~agent.fence.remove_fence`);
        a fence that was never enabled gets its half-set parameters back at once.
        """
        if self.fence != "enabled":
            with contextlib.suppress(LinkError):
                if not self.link.released:
                    self.link.params.restore_fence()
            return
        if self.link.released or self.link.telemetry.armed:
            log.warning("UAV %d: %s: the geofence stays as a safety net, with its parameters "
                        "(%s) as the agent set them", self.me,
                        "taken over" if self.link.released else "still armed",
                        ", ".join(self.link.params.held()) or "none")  # fmt: skip
            return
        try:
            remove_fence(self.link)
            self.fence = "removed"
        except LinkError as e:
            log.error("UAV %d: could not remove the geofence: %s", self.me, e)

    def launch(self, timeout_s: float = 180.0) -> None:
        """Arm, take off, enter the setpoint mode and fly to the formation position.

        Sets :attr:`ready`, or :attr:`failed` with the reason. Call after :meth:`connect`.
        """
        try:
            if not self.connected.is_set() or self.watch is None:
                raise LinkError("launch before connect")
            self._launch(self.watch, timeout_s)
        except LinkError as e:
            self.failed = str(e)
            log.error("UAV %d: launch failed: %s", self.me, e)
            return
        self.ready.set()

    def _launch(self, watch: TakeoverWatch, timeout_s: float) -> None:
        link = self.link
        fl = link.flavour
        assert fl is not None
        watch.expect(fl.takeoff_modes())
        lc = self.cfg.link  # a vehicle cut off from us stops about when the swarm holds
        fl.bound_setpoint_loss(link, lc.position_silence_s + SETPOINT_LOSS_MARGIN_S)
        t = link.telemetry
        if not (t.armed and t.alt_rel > 0.8 * self.alt_m):
            fl.takeoff(link, self.alt_m, timeout_s)
        watch.start()
        watch.at_altitude()
        here = self.local()
        if here is None:
            raise LinkError("no position after take-off")
        self.hold_at = here
        self.start_stream()
        self._halt.wait(0.5)  # PX4 wants the stream before OFFBOARD
        fl.enter_setpoint_mode(link, 10.0)
        watch.expect({fl.setpoint_mode})
        self._halt.wait(0.2)  # the first target after takeoff resets ArduCopter's speed: after it
        fl.allow_speed(link, self.cfg.v_max * SPEED_HEADROOM)
        goal = here if self.join else self.cfg.formation[self.me]
        d = math.dist(here, goal)
        if d > self.cfg.timing.arrival_tolerance_m:
            v = min(self.cfg.v_max, 5.0)
            self.fly(Leg(here, goal, Profile(self.clock() + 0.2, d, v, self.cfg.a_max)))
            deadline = self.clock() + d / v + 60.0
            while self.clock() < deadline:
                if self.taken_over() is not None:
                    raise LinkError(f"taken over on the way to the formation: {watch.detail}")
                p = self.local()
                if p is not None and math.dist(p, goal) <= self.cfg.timing.arrival_tolerance_m:
                    break
                self._halt.wait(0.1)
            else:
                raise LinkError(f"did not reach the formation position {goal}")

    # -- commands from the protocol ----------------------------------------------------

    def fly(self, leg: Leg) -> None:
        """Follow ``leg`` from now on."""
        self.hold_at = None
        self.leg = leg

    def hold(self) -> None:
        """Brake to a stop: along the current leg on the common profile, else where we are."""
        if self.leg is not None:
            self.leg = self.leg.braked(self.clock())
        else:
            self.hold_at = self.local()

    def _finish(self, mode: str, command: int, params: tuple[float, ...]) -> None:
        if self._released or self.link.released:
            log.warning("UAV %d: not sending %s: the vehicle was taken over", self.me, mode)
            return
        fl = self.link.flavour
        if self.watch is not None and fl is not None:
            self.watch.landing(fl.failsafe_modes)
        self.streaming = False
        self.link.command(command, params)
        self.link.params.restore()

    def land(self) -> None:
        """Stop streaming and land where we are."""
        self._finish("LAND", mav.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan, math.nan, math.nan, 0))

    def return_home(self) -> None:
        """Stop streaming and return to launch."""
        self._finish("RTL", mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, ())

    def close(self) -> None:
        """Stop the setpoint stream and put changed parameters back."""
        self._halt.set()
        if self._streamer is not None:
            self.pump.cancel(self._streamer)
        if self.watch is not None:
            self.watch.stop()
        self._remove_fence()
        with contextlib.suppress(LinkError):
            self.link.params.restore()

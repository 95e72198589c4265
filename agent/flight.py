"""The flight layer: take off, join the formation, then stream the common schedule.

After start-up the agent's loop calls :meth:`Flight.stream` at
``setpoint_hz``: it sends SET_POSITION_TARGET_GLOBAL_INT with the position
the current leg puts this UAV at *now* and the leg's velocity as feed-forward.
Every UAV of a plan evaluates the same ``s(t)``, so the swarm keeps the
topology however the autopilots accelerate (Theorem 4 holds for any common
``s``). A hold streams the braking point with zero velocity.

Start-up (blocking, in its own thread): wait for the autopilot, take off the
flavour's way (:mod:`agent.autopilots`), start the setpoint stream, switch to
GUIDED/OFFBOARD, raise the speed limit (after the first target: ArduCopter
resets it on the first target after takeoff), then fly a leg to the formation
position.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from agent.config import SwarmConfig
from agent.errors import LinkError
from agent.geo import to_geo, to_local
from agent.mavlink_link import MavlinkLink
from agent.protocol import Leg
from planner import Point
from planner.ulmc import Profile

__all__ = ["Flight"]

log = logging.getLogger("tpmp.flight")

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
    ) -> None:
        self.cfg = cfg
        self.me = me
        self.link = link
        self.clock = clock
        self.alt_m = cfg.altitude_of(me)
        self.leg: Leg | None = None
        self.hold_at: Point | None = None
        self.streaming = False
        self.ready = threading.Event()
        self.failed: str | None = None
        self._halt = threading.Event()
        self._streamer = threading.Thread(target=self._stream_loop, name="setpoints", daemon=True)
        self._recovering = threading.Lock()

    def _stream_loop(self) -> None:
        """Setpoints at ``setpoint_hz`` on their own thread: planning never starves the stream."""
        period = 1.0 / self.cfg.timing.setpoint_hz
        next_t = self.clock()
        while not self._halt.is_set():
            if self.link.alive():
                self.stream(self.clock())
            next_t = max(next_t + period, self.clock())
            self._halt.wait(max(0.0, next_t - self.clock()))

    def close(self) -> None:
        """Stop the setpoint stream."""
        self._halt.set()
        if self._streamer.is_alive():
            self._streamer.join(timeout=1.0)

    def in_setpoint_mode(self) -> bool:
        """True while the autopilot reports the mode that follows our setpoints."""
        fl = self.link.flavour
        return fl is not None and self.link.telemetry.custom_mode == fl.setpoint_mode

    def recover_setpoint_mode(self) -> None:
        """Ask for the setpoint mode again (in the background); the stream keeps running."""

        def attempt() -> None:
            with self._recovering:
                fl = self.link.flavour
                if fl is None or self.in_setpoint_mode():
                    return
                try:
                    fl.enter_setpoint_mode(self.link, 5.0)
                    log.warning("UAV %d: back in %s", self.me, fl.mode_name(fl.setpoint_mode))
                except LinkError as e:
                    log.error("UAV %d: cannot re-enter the setpoint mode: %s", self.me, e)

        if not self._recovering.locked():
            threading.Thread(target=attempt, name="mode-recovery", daemon=True).start()

    def local(self) -> Point | None:
        """Own position in local metres, or None before the first fix."""
        t = self.link.telemetry
        if math.isnan(t.lat):
            return None
        return to_local(self.cfg.origin, t.lat, t.lon)

    def startup(self, timeout_s: float = 180.0) -> None:
        """Take off and reach the formation position; sets :attr:`ready` or :attr:`failed`."""
        try:
            self._startup(timeout_s)
        except LinkError as e:
            self.failed = str(e)
            log.error("start-up failed: %s", e)
            return
        self.ready.set()

    def _startup(self, timeout_s: float) -> None:
        flavour = self.link.wait_heartbeat(min(60.0, timeout_s))
        log.info("UAV %d: %s autopilot, system %d", self.me, flavour.name, self.link.sysid)
        try:
            self.link.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20.0)
        except LinkError as e:
            log.warning("keeping the default position rate: %s", e)
        t = self.link.telemetry
        if not (t.armed and t.alt_rel > 0.8 * self.alt_m):
            flavour.takeoff(self.link, self.alt_m, timeout_s)
        here = self.local()
        assert here is not None
        self.hold_at = here
        self.streaming = True
        self._streamer.start()
        time.sleep(0.5)  # PX4 wants the stream before OFFBOARD
        flavour.enter_setpoint_mode(self.link, 10.0)
        time.sleep(0.2)  # the first target after takeoff resets ArduCopter's speed: set it after
        flavour.allow_speed(self.link, self.cfg.v_max * SPEED_HEADROOM)
        goal = self.cfg.formation[self.me]
        d = math.dist(here, goal)
        if d > self.cfg.timing.arrival_tolerance_m:
            v = min(self.cfg.v_max, 5.0)
            self.fly(Leg(here, goal, Profile(self.clock() + 0.2, d, v, self.cfg.a_max)))
            deadline = self.clock() + d / v + 60.0
            while self.clock() < deadline:
                p = self.local()
                if p is not None and math.dist(p, goal) <= self.cfg.timing.arrival_tolerance_m:
                    break
                time.sleep(0.1)
            else:
                raise LinkError(f"did not reach the formation position {goal}")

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

    def stream(self, now: float) -> None:
        """Send the setpoint for ``now`` (the stream thread calls it at ``setpoint_hz``)."""
        if not self.streaming:
            return
        if self.leg is not None:
            (x, y), (vx, vy) = self.leg.setpoint(now)
        elif self.hold_at is not None:
            (x, y), (vx, vy) = self.hold_at, (0.0, 0.0)
        else:
            return
        lat, lon = to_geo(self.cfg.origin, x, y)
        self.link.setpoint(lat, lon, self.alt_m, vy, vx, 0.0)

    def land(self) -> None:
        """Stop streaming and land where we are."""
        self.streaming = False
        self.link.command(mav.MAV_CMD_NAV_LAND, (0, 0, 0, math.nan, math.nan, math.nan, 0))

    def return_home(self) -> None:
        """Stop streaming and return to launch."""
        self.streaming = False
        self.link.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, ())

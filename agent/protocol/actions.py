"""What the protocol asks its adapters to do: plain frozen values, nothing else."""

from __future__ import annotations

from dataclasses import dataclass

from agent.messages import Message
from planner import Point
from planner.ulmc import Braked, Profile

__all__ = [
    "Action",
    "Depart",
    "Fly",
    "Hold",
    "Land",
    "Launch",
    "Leg",
    "Log",
    "Publish",
    "Release",
    "Send",
    "Stop",
]


@dataclass(frozen=True, slots=True)
class Publish:
    """Broadcast ``msg`` on the key of its kind."""

    msg: Message


@dataclass(frozen=True, slots=True)
class Send:
    """Deliver ``msg`` to one UAV's inbox."""

    uav: int
    msg: Message


@dataclass(frozen=True, slots=True)
class Leg:
    """A committed straight leg on the common profile.

    ``before`` is the previous leg, braked to rest, flown until this one
    departs: a plan replaced mid-flight first stops, everyone together, so
    that no autopilot is asked for a jump in velocity.
    """

    start: Point
    dest: Point
    profile: Profile | Braked
    before: Leg | None = None

    def setpoint(self, t: float) -> tuple[Point, Point]:
        """Position and velocity (m, m/s, ENU) the UAV should have at time ``t``."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before.setpoint(t)
        s, rate = self.profile.progress(t)
        dx, dy = self.dest[0] - self.start[0], self.dest[1] - self.start[1]
        return (self.start[0] + s * dx, self.start[1] + s * dy), (rate * dx, rate * dy)

    def lead(self, t: float) -> tuple[float, float] | None:
        """The common profile's lead at ``t``: its speed and what it has left to fly (m/s, m).

        Every UAV on the plan flies its share of the lead's motion, whether or
        not its own leg moves (a UAV that keeps its spot is still on the plan
        its neighbours fly), so the safety monitor bounds a neighbour's motion
        by it. None when the profile is at rest.

        Examples
        --------
        >>> p = Profile(0.0, 100.0, 10.0, 2.0)
        >>> Leg((0.0, 0.0), (0.0, 0.0), p).lead(7.5)  # this UAV stays; the lead cruises
        (10.0, 50.0)
        >>> Leg((0.0, 0.0), (0.0, 0.0), p).lead(20.0) is None  # arrived
        True
        """
        leg = self.before if self.before is not None and t < self.profile.t_dep else self
        prof = leg.profile
        base = prof.base if isinstance(prof, Braked) else prof
        s_now, rate = prof.progress(t)
        if not rate > 0:
            return None
        s_end = prof.s_stop if isinstance(prof, Braked) else 1.0
        return rate * base.length, max(0.0, s_end - s_now) * base.length

    def braked(self, t: float) -> Leg:
        """This leg stopped from time ``t`` on, along the same line and common profile."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before  # already braking into a leg that has not started
        if isinstance(self.profile, Braked):
            return (
                self
                if self.profile.t_brake <= t
                else Leg(self.start, self.dest, Braked(self.profile.base, t))
            )
        return Leg(self.start, self.dest, Braked(self.profile, t))


@dataclass(frozen=True, slots=True)
class Fly:
    """Fly ``leg`` (replacing the current one)."""

    leg: Leg


@dataclass(frozen=True, slots=True)
class Hold:
    """Brake and hold position now."""

    reason: str


@dataclass(frozen=True, slots=True)
class Land:
    """The operator's land (``home`` False) or return to launch (``home`` True)."""

    reason: str
    home: bool


@dataclass(frozen=True, slots=True)
class Launch:
    """Arm, take off and fly to the formation position (``Flight.launch``)."""


@dataclass(frozen=True, slots=True)
class Release:
    """The operator or a failsafe has the vehicle: stop every setpoint and command for good."""

    reason: str


@dataclass(frozen=True, slots=True)
class Depart:
    """This UAV is out of the swarm: return home and land (``fly_home``), then stop the agent."""

    reason: str
    fly_home: bool


@dataclass(frozen=True, slots=True)
class Stop:
    """End the agent process now with exit status ``code``."""

    code: int
    reason: str


@dataclass(frozen=True, slots=True)
class Log:
    """A line for the agent's log."""

    level: str
    text: str


Action = Publish | Send | Fly | Hold | Land | Launch | Release | Depart | Stop | Log
"""What the protocol asks its adapters to do."""

COMMANDS_VEHICLE = (Fly, Hold, Land, Launch, Depart)
"""Actions that command the vehicle: never emitted once it is released."""

"""What the protocol asks its adapters to do: plain frozen values, nothing else."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from agent.messages import Message
from planner import Point
from planner.blend import Blend, Halt, halt, sample
from planner.ulmc import Braked, Profile

__all__ = [
    "Action",
    "Compute",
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
    departs: a plan replaced mid-flight that cannot be blended first stops,
    everyone together, so that no autopilot is asked for a jump in velocity.
    ``motion``, when set, is this UAV's part of the swarm's blended motion
    (:class:`planner.blend.Blend`, ending on this leg) or of that motion
    halted along its path (:class:`planner.blend.Halt`): the setpoints come
    from it, and ``start``, ``dest`` and ``profile`` describe the leg it ends on.
    """

    start: Point
    dest: Point
    profile: Profile | Braked
    before: Leg | None = None
    motion: Blend | Halt | None = None

    @property
    def t_end(self) -> float:
        """When the UAV is at rest on this leg (or where it halted)."""
        return self.motion.t_end if self.motion is not None else self.profile.t_end

    @property
    def blending(self) -> bool:
        """True if the setpoints come from a blend or a halt, not from the straight leg."""
        return self.motion is not None

    def blending_at(self, t: float) -> bool:
        """True if the setpoint at ``t`` comes from a blend or a halt still under way (this
        leg's, or that of the plan flown until it departs); at rest, it is the end's."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before.blending_at(t)
        return self.motion is not None and t < self.motion.t_end

    def setpoint(self, t: float) -> tuple[Point, Point]:
        """Position and velocity (m, m/s, ENU) the UAV should have at time ``t``."""
        if self.before is not None and t < self.profile.t_dep:
            return self.before.setpoint(t)
        if self.motion is not None:
            return self.motion.setpoint(self.motion.ids[0], t)
        s, rate = self.profile.progress(t)
        dx, dy = self.dest[0] - self.start[0], self.dest[1] - self.start[1]
        return (self.start[0] + s * dx, self.start[1] + s * dy), (rate * dx, rate * dy)

    def track(self, ts: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Positions and velocities (arrays of shape ``(len(ts), 2)``) at the times ``ts``.

        :meth:`setpoint` at many times at once, for the safety monitor, which
        samples a neighbour's planned halt densely at the control rate.

        Examples
        --------
        >>> P, V = Leg((0.0, 0.0), (100.0, 0.0), Profile(0.0, 100.0, 10.0, 2.0)).track([1.0, 20.0])
        >>> P.tolist(), V.tolist()
        ([[1.0, 0.0], [100.0, 0.0]], [[2.0, 0.0], [0.0, 0.0]])
        """
        t = np.asarray(ts, dtype=float).reshape(-1)
        if self.before is not None and bool(np.any(t < self.profile.t_dep)):
            early = t < self.profile.t_dep
            P, V = np.empty((len(t), 2)), np.empty((len(t), 2))
            P[early], V[early] = self.before.track(t[early])
            late = replace(self, before=None).track(t[~early])
            P[~early], V[~early] = late
            return P, V
        if self.motion is not None:
            _, P, V, _ = sample(self.motion, t)
            return P[0], V[0]
        pts = [self.setpoint(float(x)) for x in t]
        P = np.array([p for p, _ in pts], dtype=float).reshape(-1, 2)
        V = np.array([v for _, v in pts], dtype=float).reshape(-1, 2)
        return P, V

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

        On a blended leg until its motion ends, every UAV would halt in ``v / a``
        of the new profile (:func:`planner.blend.halt`, :meth:`braked`): the
        lead is that profile's ``v``, with nothing known left (its path is not
        a line); during a halt, the speed that stops in the time the halt has left.
        """
        if self.before is not None and t < self.profile.t_dep:
            return self.before.lead(t)  # (the plan flown until this one departs)
        m = self.motion
        if isinstance(m, Halt):
            rate = m.clock(t)[1]  # the halt's clock: the share of the cruise still flown
            return (rate * self._cruise(), math.inf) if m.t_end > t and rate > 0 else None
        if isinstance(m, Blend) and t < m.t_end:
            return self._cruise(), math.inf
        prof = self.profile
        base = prof.base if isinstance(prof, Braked) else prof
        s_now, rate = prof.progress(t)
        if not rate > 0:
            return None
        s_end = prof.s_stop if isinstance(prof, Braked) else 1.0
        return rate * base.length, max(0.0, s_end - s_now) * base.length

    def _cruise(self) -> float:
        """The cruise speed of this leg's profile (m/s)."""
        return self.profile.base.v if isinstance(self.profile, Braked) else self.profile.v

    def braked(self, t: float) -> Leg:
        """This leg stopped from time ``t`` on, along the same path and common clock.

        On a straight leg, its profile braked (:class:`planner.ulmc.Braked`);
        on a blended leg, in its window and after it, the blend halted along
        its path (:func:`planner.blend.halt`), which every UAV does alike: UAVs
        holding either side of the window's end stop on the same clock (on the
        straight profile after it, a UAV halting a little earlier on the
        blend's clock stops elsewhere: 69.2 m edges on the demo's scenario).
        A brake the swarm plans is :meth:`planned_brake`.
        """
        if self.before is not None and t < self.profile.t_dep:
            return self.before.braked(t)  # the plan flown until this one departs stops
        m = self.motion
        if isinstance(m, Halt):
            if m.t_brake <= t:
                return self
            return Leg(self.start, self.dest, self.profile, None, Halt(m.motion, t, m.stop_s))
        if isinstance(m, Blend):
            if t < m.t_end:
                return Leg(self.start, self.dest, self.profile, None, halt(m, t))
            return Leg(self.start, self.dest, self.profile).braked(t)  # at rest already
        if isinstance(self.profile, Braked):
            return (
                self
                if self.profile.t_brake <= t
                else Leg(self.start, self.dest, Braked(self.profile.base, t))
            )
        return Leg(self.start, self.dest, Braked(self.profile, t))

    def planned_brake(self, t: float) -> Leg:
        """This leg as a planned brake-to-rest from ``t`` stops it (``Decision.t_brake``).

        The swarm plans a brake only on a straight course (never inside a
        blend's window), on its common profile, as the coordinator does
        (``Committed.braked``, :func:`planner.blend.brake`): after a blend's
        window, on the course it ends on, not on the blend's clock as a hold
        (:meth:`braked`) halts it.

        Examples
        --------
        >>> from planner.blend import blend_into, course
        >>> old = course({0: (0.0, 0.0)}, {0: (300.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
        >>> b = blend_into(old, {0: (250.0, 20.0)}, 10.0, v_max=10.0, a_max=2.0)
        >>> leg = Leg(b.new.start[0], b.new.dest[0], b.new.profile, None, b)
        >>> t = b.t0 + b.duration_s + 1.0
        >>> leg.planned_brake(t).motion is None, type(leg.braked(t).motion).__name__
        (True, 'Halt')
        """
        if isinstance(self.motion, Blend) and t >= self.motion.t0 + self.motion.duration_s:
            return Leg(self.start, self.dest, self.profile).braked(t)
        return self.braked(t)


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


@dataclass(frozen=True, slots=True)
class Compute:
    """Run ``job`` off the protocol's call, then hand its result back with a fresh clock.

    The protocol's expensive planning (the coordinator's motion into a new
    plan: blend, braking, obstacle checks, route) is a pure callable over
    immutable inputs. An adapter runs it where it does not stall its loop
    (the node: in a worker process, :mod:`agent.planning`) and feeds the result back as
    ``proto.computed(token, job(), now)`` with ``now`` read when it is done;
    a harness runs it inline. Whatever ``job`` raises is fed back as the
    result (the exception itself), never lost.
    """

    token: int
    job: Callable[[], object]


Action = Publish | Send | Fly | Hold | Land | Launch | Release | Depart | Stop | Log | Compute
"""What the protocol asks its adapters to do."""

COMMANDS_VEHICLE = (Fly, Hold, Land, Launch, Depart)
"""Actions that command the vehicle: never emitted once it is released."""

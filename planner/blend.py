"""Re-planning without stopping: blend the running motion into a new ULMC plan.

When a midway target is folded in (Alg. 4), the swarm flies a new ULMC plan
``p_new`` from where it is. Starting it at rest from moving positions would ask
every autopilot for a jump in velocity; braking to rest first costs ``v/a``
seconds and the distance flown while braking. Instead every UAV flies

    q_i(t) = (1 - w(t)) p_old,i(t) + w(t) p_new,i(t)

where ``p_old`` is the running motion continued to its destinations, ``p_new``
the new plan (a :class:`~planner.ulmc.Profile` departing at the switch time
``t0`` from the switch positions, at rest), and ``w`` one quintic smoothstep
from 0 at ``t0`` to 1 at ``t0 + T_w``, common to all UAVs.

* Topology. Every Ẽ edge of ``q`` is the same convex combination of that edge
  in ``p_old`` and in ``p_new`` at the same instant, so its length is at most
  ``(1-w)|e_old| + w|e_new| <= r_c - margin`` (triangle inequality); both
  plans keep it by Theorem 4. A blend of a blend keeps it the same way.
* Continuity. ``p_new(t0) = p_old(t0)``; ``w = w' = w'' = 0`` at ``t0`` and
  ``w = 1, w' = w'' = 0`` at ``t0 + T_w``, so position, velocity and
  acceleration are continuous at both ends of the window.
* Limits. ``q' = (1-w)p_old' + w p_new' + w'(p_new - p_old)`` and
  ``q'' = (1-w)p_old'' + w p_new'' + 2w'(p_new' - p_old') + w''(p_new - p_old)``.
  The extra terms shrink as ``T_w`` grows (``|w'| <= 15/(8 T_w)``,
  ``|w''| <= 10/(sqrt(3) T_w²)``) while ``|p_new - p_old|`` grows at most
  like the distance flown in the window; :func:`blend_into` takes the
  shortest ``T_w`` of a geometric grid whose window, sampled densely with every
  breakpoint of both profiles, stays within the limits, and returns ``None``
  (brake instead) when no ``T_w`` up to a cap does.

A :class:`Course` (one straight ULMC plan of the whole swarm on a common
profile) and a :class:`Blend` (old motion, new course, ``t0``, ``duration_s``)
are small frozen values; :func:`motion_to_dict` and :func:`motion_from_dict`
turn them into JSON-able dicts and back, and ``setpoint(uav, t)`` gives one
UAV's position and velocity, so an agent can fly its own ``q_i(t)`` from the
description alone. See ``docs/interpretations.md`` ("Re-planning without
stopping") for the proof and the limits.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from planner.errors import InfeasibleError
from planner.geometry import Point
from planner.ulmc import Braked, Profile

__all__ = [
    "A_HEADROOM",
    "HALT_CAP",
    "MAX_BLEND_S",
    "MAX_HALT_FACTOR",
    "V_HEADROOM",
    "Blend",
    "Course",
    "Halt",
    "Motion",
    "Transition",
    "blend_into",
    "brake",
    "breakpoints",
    "course",
    "extremes",
    "halt",
    "halt_time",
    "motion_from_dict",
    "motion_to_dict",
    "sample",
    "settle",
    "smoothstep",
    "transition",
]

V_HEADROOM = 1.0
"""Blended speed limit as a multiple of the plans' cruise ``v_max``.

No headroom: PX4's OFFBOARD is capped by ``MPC_XY_VEL_MAX``, which the agent
sets to ``v_max``, so a faster setpoint would not be flown.
"""

A_HEADROOM = 1.25
"""Blended acceleration limit as a multiple of the plans' ``a_max``.

The plans accelerate at ``a_max`` (2 m/s² by default); 1.25 of it (2.5 m/s²)
stays under both autopilots' default horizontal limits (ArduCopter
``WPNAV_ACCEL`` 250 cm/s², PX4 ``MPC_ACC_HOR`` 3 m/s²).
"""

MAX_BLEND_S = 60.0
"""Longest blend window :func:`blend_into` tries, in seconds; beyond it, brake."""

_SLACK = 0.02
"""Fraction of the acceleration limit :func:`blend_into` keeps free for what sampling misses.

Speed gets none: the running plan may already cruise at the limit. Between
samples ``h`` apart the speed can only rise by about ``jerk h² / 8`` past a
smooth maximum (breakpoints are sampled on both sides), under 0.1 % here. A
window that passes on ``_SAMPLES`` samples is confirmed on five times as many.
"""

_SAMPLES = 96
"""Uniform samples per blend window in :func:`blend_into` (breakpoints come on top)."""

_FLYING_FRACTIONS = (1.0, 0.95, 0.85, 0.7, 0.5)
"""Fractions of the best-matching start speed :func:`blend_into` tries for the new plan."""

_MAX_DEPTH = 8
"""Deepest nesting of blends :func:`motion_from_dict` accepts."""

Array = npt.NDArray[np.float64]


def smoothstep(x: npt.ArrayLike) -> tuple[Array, Array, Array]:
    """The quintic smoothstep ``w(x) = 10x³ - 15x⁴ + 6x⁵`` and its first two derivatives.

    At each of ``x``; clamped to ``(0, 0, 0)`` for ``x <= 0`` and ``(1, 0, 0)``
    for ``x >= 1``; both derivatives vanish at both ends, so a blend joins its
    two motions with continuous velocity and acceleration.

    Examples
    --------
    >>> [c.tolist() for c in smoothstep([-3.0, 0.0, 0.5, 1.0, 2.0])]
    [[0.0, 0.0, 0.5, 1.0, 1.0], [0.0, 0.0, 1.875, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]]
    """
    x = np.asarray(x, dtype=float)
    x2 = x * x
    inside, past = (x > 0) & (x < 1), x >= 1
    w = np.where(inside, x2 * x * (10 - 15 * x + 6 * x2), np.where(past, 1.0, 0.0))
    d1 = np.where(inside, 30 * x2 * (1 - 2 * x + x2), 0.0)
    return w, d1, np.where(inside, 60 * x * (1 - 3 * x + 2 * x2), 0.0)


def _check_points(points: Mapping[int, Point], what: str) -> None:
    for u, p in points.items():
        if len(p) != 2 or not all(math.isfinite(c) for c in p):
            raise InfeasibleError(f"{what} of UAV {u} is not a finite point: {p!r}")


@dataclass(frozen=True, slots=True)
class Course:
    """One ULMC plan of the swarm: straight legs ``start -> dest`` on one common profile.

    Every UAV is at ``start + s(t) (dest - start)`` with the profile's ``s(t)``,
    so Theorem 4 holds for any profile (accelerating, cruising, braked).

    Examples
    --------
    >>> c = course({0: (0.0, 0.0), 1: (0.0, 10.0)}, {0: (100.0, 0.0), 1: (50.0, 10.0)},
    ...            t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> c.t_end, c.setpoint(1, 15.0)
    (15.0, ((50.0, 10.0), (0.0, 0.0)))
    >>> c.setpoint(0, 5.0)
    ((25.0, 0.0), (10.0, 0.0))
    """

    start: Mapping[int, Point]
    dest: Mapping[int, Point]
    profile: Profile | Braked

    def __post_init__(self) -> None:
        if set(self.start) != set(self.dest):
            raise InfeasibleError("course: start and destination name different UAVs")
        _check_points(self.start, "start")
        _check_points(self.dest, "destination")

    @property
    def ids(self) -> tuple[int, ...]:
        """The UAVs, sorted."""
        return tuple(sorted(self.start))

    @property
    def t_end(self) -> float:
        """When every UAV is at rest at the end of its leg (or where it braked)."""
        return self.profile.t_end

    @property
    def final(self) -> dict[int, Point]:
        """Where every UAV comes to rest (its destination, or where the braked profile stops)."""
        return self.positions(self.t_end)

    def positions(self, t: float) -> dict[int, Point]:
        """Every UAV's position at time ``t``."""
        return _positions(self, t)

    def setpoint(self, uav: int, t: float) -> tuple[Point, Point]:
        """Position (m) and velocity (m/s) of ``uav`` at time ``t``."""
        return _setpoint(self, uav, t)

    def only(self, uavs: Iterable[int]) -> Course:
        """The same course restricted to ``uavs`` (what one agent needs to fly its own leg)."""
        keep = set(uavs)
        return Course(
            {u: p for u, p in self.start.items() if u in keep},
            {u: p for u, p in self.dest.items() if u in keep},
            self.profile,
        )


@dataclass(frozen=True, slots=True)
class Blend:
    """``q(t) = (1 - w) old(t) + w new(t)``, ``w`` the smoothstep over ``[t0, t0 + duration_s]``.

    Before ``t0`` this is ``old``; from ``t0 + duration_s`` on it is ``new``.

    Examples
    --------
    >>> old = course({0: (0.0, 0.0)}, {0: (200.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> b = blend_into(old, {0: (150.0, 0.0)}, 10.0, v_max=10.0, a_max=2.0)
    >>> assert isinstance(b, Blend)
    >>> round(b.duration_s, 2), b.setpoint(0, 10.0) == old.setpoint(0, 10.0)
    (0.5, True)
    >>> b.setpoint(0, 10.0) == old.setpoint(0, 10.0)
    True
    >>> b.dest, b.t_end == b.new.t_end
    ({0: (150.0, 0.0)}, True)
    >>> Blend(old, old, 0.0, 0.0)
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: blend duration must be positive and finite, got 0.0
    """

    old: Course | Blend
    new: Course
    t0: float
    duration_s: float
    halt_s: float | None = field(default=None, compare=False)
    """The stop time of a hold on this blend, common to every UAV (:func:`halt_time` of the
    whole swarm's motion); None: computed from this motion when first needed."""

    def __post_init__(self) -> None:
        if self.halt_s is not None and not (math.isfinite(self.halt_s) and self.halt_s > 0):
            raise InfeasibleError(f"blend halt time must be positive and finite, got {self.halt_s}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise InfeasibleError(
                f"blend duration must be positive and finite, got {self.duration_s}"
            )
        if not math.isfinite(self.t0):
            raise InfeasibleError(f"blend start must be finite, got {self.t0}")
        if set(self.old.ids) != set(self.new.ids):
            raise InfeasibleError("blend: old and new motions name different UAVs")

    @property
    def ids(self) -> tuple[int, ...]:
        """The UAVs, sorted."""
        return self.new.ids

    @property
    def t_end(self) -> float:
        """When the swarm is at rest on the new course's destinations."""
        return max(self.t0 + self.duration_s, self.new.t_end)

    @property
    def dest(self) -> Mapping[int, Point]:
        """The new course's destinations, where the blend ends."""
        return self.new.dest

    @property
    def final(self) -> dict[int, Point]:
        """Where every UAV comes to rest."""
        return self.new.final

    def positions(self, t: float) -> dict[int, Point]:
        """Every UAV's position at time ``t``."""
        return _positions(self, t)

    def setpoint(self, uav: int, t: float) -> tuple[Point, Point]:
        """Position (m) and velocity (m/s) of ``uav`` at time ``t``."""
        return _setpoint(self, uav, t)

    def only(self, uavs: Iterable[int]) -> Blend:
        """The same blend restricted to ``uavs``, halting on the whole swarm's common clock.

        The restriction keeps :attr:`halt_s` of the whole motion (computed here if not
        yet), so a UAV that holds its own part stops on the same clock as every other.
        """
        keep = list(uavs)
        halt_s = self.halt_s if self.halt_s is not None else halt_time(self)
        old, new = _restrict(self.old, keep), self.new.only(keep)
        return Blend(old, new, self.t0, self.duration_s, halt_s)


def _restrict(m: Course | Blend, keep: list[int]) -> Course | Blend:
    """``m`` restricted to ``keep``, the blends it nests with their halt times as they are
    (only the outermost one's is ever flown: a hold halts the motion, not its parts)."""
    if isinstance(m, Course):
        return m.only(keep)
    return Blend(_restrict(m.old, keep), m.new.only(keep), m.t0, m.duration_s, m.halt_s)


Motion = Course | Blend

_T = TypeVar("_T")


def motion_key(motion: Motion) -> tuple[object, ...]:
    """A hashable value equal for equal motions: every number that defines it (not
    ``halt_s``, which is derived from the rest).

    Examples
    --------
    >>> a = course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> b = course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> motion_key(a) == motion_key(b), motion_key(a) == motion_key(course(
    ...     {0: (0.0, 0.0)}, {0: (100.0, 1.0)}, t_dep=0.0, v_max=10.0, a_max=2.0))
    (True, False)
    """
    if isinstance(motion, Course):
        return ("course", tuple(sorted(motion.start.items())),
                tuple(sorted(motion.dest.items())), motion.profile)  # fmt: skip
    return ("blend", motion_key(motion.old), motion_key(motion.new), motion.t0, motion.duration_s)


class _Memo:
    """The last ``size`` results of a costly pure function of a motion, by key; thread-safe.

    Two callers missing the same key at once both compute it (the same value).
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self._done: OrderedDict[tuple[object, ...], Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple[object, ...], compute: Callable[[], _T]) -> _T:
        with self._lock:
            if key in self._done:
                self._done.move_to_end(key)
                value: _T = self._done[key]
                return value
        value = compute()
        with self._lock:
            self._done[key] = value
            while len(self._done) > self.size:
                self._done.popitem(last=False)
        return value


_HALTS = _Memo(16)
_EXTREMES = _Memo(64)
"""What the swarm flies: one course, or a blend (possibly of blends) into a course."""


@dataclass(frozen=True, slots=True)
class Halt:
    """``motion`` halted along its own path: every UAV slows down on the same clock.

    From ``t_brake`` the motion's clock runs at the rate
    ``rho(u) = 1 - 3u² + 2u³``, ``u = (t - t_brake) / stop_s``, falling smoothly
    from 1 to 0 over ``stop_s`` seconds: each UAV flies ``q(tau(t))`` with
    ``tau' = rho``, ``tau = t_brake + stop_s (u - u³ + u⁴/2)``, and stops at
    ``q(t_brake + stop_s / 2)``. The configuration at every instant is one
    ``motion`` passes through, so every Ẽ edge keeps its bound when every UAV
    halts from the same ``t_brake`` with the same ``stop_s``. Position,
    velocity and acceleration are continuous at both ends (``rho' = 0`` there).
    The halt's acceleration is ``rho² q'' + rho' q'``; :func:`halt_time` picks
    ``stop_s`` so that it stays within the blend's limit for any ``t_brake``.

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (200.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> h = Halt(c, 10.0, 10.0)
    >>> h.t_end, h.setpoint(0, 10.0), h.setpoint(0, 20.0)
    (20.0, ((75.0, 0.0), (10.0, 0.0)), ((125.0, 0.0), (0.0, 0.0)))
    """

    motion: Motion
    t_brake: float
    stop_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stop_s) and self.stop_s > 0 and math.isfinite(self.t_brake)):
            raise InfeasibleError(f"halt needs a finite time and stop_s > 0, got {self.stop_s}")

    @property
    def ids(self) -> tuple[int, ...]:
        """The UAVs, sorted."""
        return self.motion.ids

    @property
    def t_end(self) -> float:
        """When every UAV is at rest: ``stop_s`` after ``t_brake``, or when the motion ends."""
        left = (self.motion.t_end - self.t_brake) / self.stop_s  # motion time left, in stop_s
        if left <= 0:
            return self.t_brake
        if left >= 0.5:
            return self.t_brake + self.stop_s
        lo, hi = 0.0, 1.0  # the clock's advance u - u³ + u⁴/2 rises with u (its rate is >= 0)
        for _ in range(60):
            mid = (lo + hi) / 2
            if mid - mid**3 + mid**4 / 2 < left:
                lo = mid
            else:
                hi = mid
        return self.t_brake + self.stop_s * hi

    def clock(self, t: float) -> tuple[float, float, float]:
        """The motion's time at ``t``, its rate and the rate's derivative."""
        u = (t - self.t_brake) / self.stop_s
        if u <= 0:
            return (t, 1.0, 0.0)
        if u >= 1:
            return (self.t_brake + self.stop_s / 2, 0.0, 0.0)
        return (
            self.t_brake + self.stop_s * (u - u**3 + u**4 / 2),
            1 - 3 * u * u + 2 * u**3,
            -6 * u * (1 - u) / self.stop_s,
        )

    def clocks(self, t: Array) -> tuple[Array, Array, Array]:
        """:meth:`clock` at each of the times ``t``."""
        u = (t - self.t_brake) / self.stop_s
        inside, past = (u > 0) & (u < 1), u >= 1
        end = self.t_brake + self.stop_s / 2
        tau = np.where(inside, self.t_brake + self.stop_s * (u - u**3 + u**4 / 2), t)
        rate = np.where(inside, 1 - 3 * u * u + 2 * u**3, np.where(past, 0.0, 1.0))
        drate = np.where(inside, -6 * u * (1 - u) / self.stop_s, 0.0)
        return np.where(past, end, tau), rate, drate

    def positions(self, t: float) -> dict[int, Point]:
        """Every UAV's position at time ``t``."""
        return _positions(self, t)

    def setpoint(self, uav: int, t: float) -> tuple[Point, Point]:
        """Position (m) and velocity (m/s) of ``uav`` at time ``t``."""
        return _setpoint(self, uav, t)

    def only(self, uavs: Iterable[int]) -> Halt:
        """The same halt restricted to ``uavs``."""
        return Halt(self.motion.only(uavs), self.t_brake, self.stop_s)


def course(
    start: Mapping[int, Point],
    dest: Mapping[int, Point],
    *,
    t_dep: float,
    v_max: float,
    a_max: float,
) -> Course:
    """The ULMC course ``start -> dest`` departing at rest at ``t_dep`` on the common profile.

    The longest leg accelerates at ``a_max``, cruises at ``v_max`` and brakes
    at ``a_max``; the others are scaled down (:class:`~planner.ulmc.Profile`).

    Examples
    --------
    >>> course({}, {}, t_dep=2.0, v_max=10.0, a_max=2.0).t_end
    2.0
    >>> course({0: (0.0, 0.0)}, {0: (0.0, 0.0)}, t_dep=2.0, v_max=10.0, a_max=2.0).setpoint(0, 3.0)
    ((0.0, 0.0), (0.0, 0.0))
    """
    longest = max((math.dist(start[u], dest[u]) for u in start if u in dest), default=0.0)
    return Course(dict(start), dict(dest), Profile(t_dep, longest, v_max, a_max))


def brake(motion: Course, t: float) -> Course:
    """``motion`` braked to rest from ``t`` on, along its lines (:class:`~planner.ulmc.Braked`).

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (200.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> b = brake(c, 10.0)
    >>> b.t_end, b.final
    (15.0, {0: (100.0, 0.0)})
    >>> brake(b, 12.0) == b  # braking later than it already brakes changes nothing
    True
    """
    p = motion.profile
    if isinstance(p, Braked):
        return motion if p.t_brake <= t else Course(motion.start, motion.dest, Braked(p.base, t))
    return Course(motion.start, motion.dest, Braked(p, t))


def halt(motion: Motion, t: float) -> Halt:
    """``motion`` halted along its path from ``t`` on, on the common clock of :func:`halt_time`.

    Every UAV that halts the same motion from the same time stops in the same
    configuration, one the motion passes through (:class:`Halt`). A blend
    restricted to some UAVs (:meth:`Blend.only`) carries the whole swarm's
    stop time, so each UAV halting its own part halts on the same clock.

    Examples
    --------
    >>> old = course({0: (0.0, 0.0)}, {0: (200.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> b = blend_into(old, {0: (150.0, 30.0)}, 10.0, v_max=10.0, a_max=2.0)
    >>> h = halt(b, 11.0)
    >>> h.stop_s >= 5.0, h.setpoint(0, 11.0) == b.setpoint(0, 11.0), h.setpoint(0, h.t_end)[1]
    (True, True, (0.0, 0.0))
    """
    stop_s = motion.halt_s if isinstance(motion, Blend) and motion.halt_s is not None else None
    return Halt(motion, t, stop_s if stop_s is not None else halt_time(motion))


_HALT_U = np.linspace(0.0, 1.0, 65)[1:-1]
"""Points of the halt's clock (``u`` in :class:`Halt`) at which :func:`halt_time` checks it."""

_HALT_STEP_S = 0.05
"""Longest step between the motion's samples in :func:`halt_time`."""

_HALT_MAX_SAMPLES = 600
"""Most samples of the motion :func:`halt_time` takes (a longer motion gets longer steps)."""

MAX_HALT_FACTOR = 8.0
"""Longest halt :func:`halt_time` gives, in ``v / a`` of the newest course (then at its limit)."""

HALT_CAP = 3.0
"""Longest halt a blend of :func:`blend_into` may need, in ``v / a``: a window whose halt would
take longer (its acceleration too near the limit for a hold to slow it) is not taken. A
straight course braking at ``a_max`` into its destination already needs 2.28 ``v / a``."""


def halt_time(motion: Motion, *, a_limit: float | None = None) -> float:
    """:func:`_halt_time`, remembered for the last few motions (:class:`_Memo`): every agent
    of a swarm computes it for the same decided blend, and several agents may share one
    process (a simulation host); at K = 50 it takes some 40 ms."""
    return _HALTS.get(("halt", motion_key(motion), a_limit), lambda: _halt_time(motion, a_limit))


def _halt_time(motion: Motion, a_limit: float | None) -> float:
    """The stop time of a hold on ``motion`` that keeps the acceleration limit from any instant.

    A halt from ``t_b`` flies ``q(tau)`` with acceleration
    ``rho² q''(tau) - (k(u) / S) q'(tau)``, ``rho = 1 - 3u² + 2u³``,
    ``k = 6u(1 - u)`` (:class:`Halt`). Every hold instant reaches each motion
    time ``tau`` at every ``u``, so the halt keeps ``|acc| <= a`` from every
    instant if it does for every pair ``(tau, u)``. For one pair that is a
    quadratic in ``x = 1 / S``, ``k²|q'|² x² - 2 rho² k (q''·q') x + rho⁴|q''|² - a² <= 0``,
    whose larger root bounds ``x``; the stop time is the largest ``1 / x`` over the
    motion's samples (every ``_HALT_STEP_S`` and both sides of every breakpoint),
    every UAV and 63 values of ``u``, with the 2 % of the limit blend windows keep
    for what sampling misses. Never shorter than ``v / a`` of the newest course,
    never longer than :data:`MAX_HALT_FACTOR` times that (a motion that breaks the
    limit itself gets the longest). The same motion gives the same time on
    every agent: the swarm's common stop time. A blend is sampled from its
    earliest nested window on: a blend from a running blend is flown (and may
    be held) from the moment it is decided, before its own window opens.

    ``a_limit`` defaults to ``A_HEADROOM * a_max`` (the blend's limit).

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (300.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> round(halt_time(c), 1)  # a hold as the leg brakes at 2 m/s² must add only 0.45 more
    11.4
    >>> halt_time(course({0: (0.0, 0.0)}, {0: (0.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0))
    5.0
    """
    newest = motion if isinstance(motion, Course) else motion.new
    p = newest.profile
    base = p.base if isinstance(p, Braked) else p
    floor = base.v / base.a
    a = (A_HEADROOM * base.a if a_limit is None else a_limit) * (1 - _SLACK)
    t_from = _first_window(motion) if isinstance(motion, Blend) else base.t_dep
    t_to = motion.t_end
    if not motion.ids or not t_to > t_from:
        return floor
    n = min(_HALT_MAX_SAMPLES, math.ceil((t_to - t_from) / _HALT_STEP_S) + 1)
    _, _, V, A = sample(motion, _window_times(motion, t_from, t_to, n))
    VV = np.sum(V * V, axis=-1).reshape(-1, 1)
    AV = np.sum(A * V, axis=-1).reshape(-1, 1)
    AA = np.sum(A * A, axis=-1).reshape(-1, 1)
    u = _HALT_U.reshape(1, -1)
    r, k = (1 - 3 * u * u + 2 * u**3) ** 2, 6 * u * (1 - u)
    quad = k * k * VV  # the coefficients of x², -2x and 1, per sample and u
    lin = r * k * AV
    const = r * r * AA - a * a
    moving = quad > 1e-12
    if np.any(moving & (const >= 0)):
        return MAX_HALT_FACTOR * floor  # the motion itself is at (or past) the limit
    root = (lin + np.sqrt(np.maximum(lin * lin - quad * const, 0.0))) / np.where(moving, quad, 1.0)
    need = float(np.max(np.where(moving, 1.0 / np.maximum(root, 1e-300), 0.0), initial=0.0))
    return min(MAX_HALT_FACTOR * floor, max(floor, need))


def _first_window(motion: Blend) -> float:
    """When the earliest window nested in ``motion`` opens."""
    while isinstance(motion.old, Blend):
        motion = motion.old
    return motion.t0


def settle(motion: Motion, t: float) -> Motion:
    """``motion`` with every blend that has finished by time ``t`` replaced by its new course.

    Flying the result from ``t`` on is the same as flying ``motion``; it keeps
    nested blends shallow.

    Examples
    --------
    >>> old = course({0: (0.0, 0.0)}, {0: (200.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> b = blend_into(old, {0: (150.0, 0.0)}, 10.0, v_max=10.0, a_max=2.0)
    >>> assert isinstance(b, Blend)
    >>> settle(b, b.t0 + b.duration_s) == b.new, settle(b, b.t0) == b, settle(old, 5.0) == old
    (True, True, True)
    """
    if isinstance(motion, Course):
        return motion
    if t >= motion.t0 + motion.duration_s:
        return motion.new
    old = settle(motion.old, t)
    return motion if old is motion.old else Blend(old, motion.new, motion.t0, motion.duration_s)


def breakpoints(motion: Motion) -> list[float]:
    """Times where ``motion``'s acceleration may jump (profile phase changes, blend ends), sorted.

    Examples
    --------
    >>> breakpoints(course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0))
    [0.0, 5.0, 10.0, 15.0]
    >>> breakpoints(course({0: (0.0, 0.0)}, {0: (0.0, 0.0)}, t_dep=1.0, v_max=10.0, a_max=2.0))
    [1.0]
    """
    out: set[float] = set()
    _breaks(motion, out)
    return sorted(out)


def _profile_breaks(p: Profile | Braked, out: set[float]) -> None:
    if isinstance(p, Braked):
        base: set[float] = set()
        _profile_breaks(p.base, base)
        out.update(t for t in base if t < p.t_brake)
        out.update((p.t_brake, p.t_end))
        return
    out.add(p.t_dep)
    if p.length > 0:
        ramp = min(p.v, math.sqrt(p.length * p.a)) / p.a
        out.update((p.t_dep + ramp, p.t_end - ramp, p.t_end))


def _breaks(motion: Motion, out: set[float]) -> None:
    if isinstance(motion, Course):
        _profile_breaks(motion.profile, out)
        return
    _breaks(motion.old, out)
    _breaks(motion.new, out)
    out.update((motion.t0, motion.t0 + motion.duration_s))


def sample(motion: Motion | Halt, ts: npt.ArrayLike) -> tuple[tuple[int, ...], Array, Array, Array]:
    """Positions, velocities and accelerations of every UAV at the times ``ts``.

    Returns ``(ids, P, V, A)`` with arrays of shape ``(len(ids), len(ts), 2)``
    in ENU metres, m/s and m/s².

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> ids, P, V, A = sample(c, [1.0, 6.5])
    >>> ids, P[0].tolist(), V[0].tolist(), A[0].tolist()
    ((0,), [[1.0, 0.0], [40.0, 0.0]], [[2.0, 0.0], [10.0, 0.0]], [[2.0, 0.0], [0.0, 0.0]])
    >>> sample(c, [])[1].shape
    (1, 0, 2)
    """
    t = np.asarray(ts, dtype=float).reshape(-1)
    ids = motion.ids
    P, V, A = _eval(motion, ids, t)
    return ids, P, V, A


def _column(values: Array) -> Array:
    """Per-time scalars shaped to broadcast over ``(uav, time, xy)``."""
    return np.asarray(values, dtype=float).reshape(1, -1, 1)


def _eval(motion: Motion | Halt, ids: tuple[int, ...], t: Array) -> tuple[Array, Array, Array]:
    if isinstance(motion, Halt):
        tau, rate, drate = motion.clocks(t)
        rate, drate = _column(rate), _column(drate)
        P, V, A = _eval(motion.motion, ids, tau)
        return P, rate * V, rate * rate * A + drate * V
    if isinstance(motion, Course):
        S = np.array([motion.start[u] for u in ids], dtype=float).reshape(len(ids), 1, 2)
        L = np.array([motion.dest[u] for u in ids], dtype=float).reshape(len(ids), 1, 2) - S
        s, rate, acc = (_column(c) for c in motion.profile.evaluate(t))
        return S + s * L, rate * L, acc * L
    x = (t - motion.t0) / motion.duration_s
    if t.size and bool(np.all(x >= 1.0)):  # past the window: the new motion alone
        return _eval(motion.new, ids, t)
    if t.size and bool(np.all(x <= 0.0)):  # before it: the old alone (nested blends prune)
        return _eval(motion.old, ids, t)
    Po, Vo, Ao = _eval(motion.old, ids, t)
    Pn, Vn, An = _eval(motion.new, ids, t)
    w, d1, d2 = smoothstep(x)
    w, w1, w2 = _column(w), _column(d1 / motion.duration_s), _column(d2 / motion.duration_s**2)
    D = Pn - Po
    return (
        Po + w * D,
        (1 - w) * Vo + w * Vn + w1 * D,
        (1 - w) * Ao + w * An + 2 * w1 * (Vn - Vo) + w2 * D,
    )


def _positions(motion: Motion | Halt, t: float) -> dict[int, Point]:
    ids, P, _, _ = sample(motion, [t])
    return {u: (float(P[k, 0, 0]), float(P[k, 0, 1])) for k, u in enumerate(ids)}


def _setpoint(motion: Motion | Halt, uav: int, t: float) -> tuple[Point, Point]:
    if uav not in motion.ids:
        raise InfeasibleError(f"UAV {uav} is not on this motion")
    P, V, _ = _eval(motion, (uav,), np.array([t], dtype=float))
    return (float(P[0, 0, 0]), float(P[0, 0, 1])), (float(V[0, 0, 0]), float(V[0, 0, 1]))


def _window_times(motion: Motion, t_from: float, t_to: float, samples: int) -> Array:
    """Uniform samples of ``[t_from, t_to]`` plus every breakpoint inside, from both sides."""
    eps = 1e-9 * max(1.0, abs(t_to))
    inner = [b for b in breakpoints(motion) if t_from <= b <= t_to]
    extra = [x for b in inner for x in (b - eps, b + eps)]
    ts = np.concatenate([np.linspace(t_from, t_to, max(2, samples)), np.array(extra, dtype=float)])
    return np.unique(np.clip(ts, t_from, t_to))


def extremes(
    motion: Motion, t_from: float, t_to: float, *, samples: int = 400
) -> tuple[float, float]:
    """The largest speed (m/s) and acceleration (m/s²) of any UAV over ``[t_from, t_to]``.

    Sampled uniformly (``samples`` points) and on both sides of every breakpoint.

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (100.0, 0.0)}, t_dep=0.0, v_max=10.0, a_max=2.0)
    >>> extremes(c, 0.0, 20.0)
    (10.0, 2.0)
    >>> extremes(course({}, {}, t_dep=0.0, v_max=10.0, a_max=2.0), 0.0, 1.0)
    (0.0, 0.0)
    """
    if not motion.ids:
        return (0.0, 0.0)

    def peaks() -> tuple[float, float]:
        _, _, V, A = sample(motion, _window_times(motion, t_from, t_to, samples))
        return float(np.max(np.hypot(V[..., 0], V[..., 1]))), float(
            np.max(np.hypot(A[..., 0], A[..., 1]))
        )

    return _EXTREMES.get(("extremes", motion_key(motion), t_from, t_to, samples), peaks)


def blend_into(
    running: Motion,
    dest: Mapping[int, Point],
    t0: float,
    *,
    v_max: float,
    a_max: float,
    v_limit: float | None = None,
    a_limit: float | None = None,
    max_duration_s: float = MAX_BLEND_S,
    flown_from: float | None = None,
) -> Motion | None:
    """Blend ``running`` at time ``t0`` into a new ULMC course to ``dest``, or None to brake.

    Parameters
    ----------
    running : Course or Blend
        What the swarm flies now; continued to its destinations as ``p_old``.
    dest : mapping of int to Point
        The new destinations (TP3's), for the same UAVs.
    t0 : float
        The switch time; the new course departs from ``running``'s positions
        at ``t0``, at rest, on the common profile (``v_max``, ``a_max``).
    v_limit, a_limit : float, optional
        The limits the blended motion must keep, defaults ``V_HEADROOM * v_max``
        and ``A_HEADROOM * a_max``.
    max_duration_s : float
        Longest window tried.
    flown_from : float, optional
        When the result starts being flown (default ``t0``): the blends of
        ``running`` whose windows are still open then are kept (:func:`settle`),
        so that the result is ``running`` itself until ``t0``.

    Returns
    -------
    Blend, Course or None
        Among the new plan from rest and a few flying starts, and windows of
        a geometric grid from 0.5 s, the blend that arrives first while keeping
        both limits (2 % to spare on acceleration) over the densely sampled
        window. The new course itself when ``running`` is at rest at ``t0``
        (nothing to blend). None when no window up to ``max_duration_s``
        keeps the limits: the caller brakes instead.

    Examples
    --------
    >>> old = course({0: (0.0, 0.0), 1: (0.0, 30.0)}, {0: (300.0, 0.0), 1: (300.0, 30.0)},
    ...              t_dep=0.0, v_max=12.0, a_max=2.0)
    >>> b = blend_into(old, {0: (350.0, 40.0), 1: (350.0, 70.0)}, 15.0, v_max=12.0, a_max=2.0)
    >>> assert isinstance(b, Blend)
    >>> round(b.duration_s, 2), round(b.t_end, 2)  # braking first would arrive at 41.55 s
    (4.68, 35.78)
    >>> blend_into(old, {0: (-300.0, 0.0), 1: (-300.0, 30.0)}, 15.0, v_max=12.0, a_max=2.0,
    ...            max_duration_s=5.0) is None  # a reversal needs a long window
    True
    >>> blend_into(old, {0: (300.0, 0.0), 1: (300.0, 30.0)}, 40.0, v_max=12.0, a_max=2.0).t_end
    40.0
    """
    if set(dest) != set(running.ids):
        raise InfeasibleError("blend: the new destinations name different UAVs")
    _check_points(dest, "destination")
    v_lim = V_HEADROOM * v_max if v_limit is None else v_limit
    a_lim = A_HEADROOM * a_max if a_limit is None else a_limit
    if not (v_lim > 0 and a_lim > 0 and math.isfinite(v_lim) and math.isfinite(a_lim)):
        raise InfeasibleError(f"blend limits must be positive and finite, got {v_lim}, {a_lim}")
    running = settle(running, t0 if flown_from is None else min(flown_from, t0))
    _, _, Vel, Acc = sample(running, [t0])
    if not np.any(Vel) and not np.any(Acc):  # at rest: the new plan joins without a blend
        return course(running.positions(t0), dest, t_dep=t0, v_max=v_max, a_max=a_max)
    best: Blend | None = None
    for new in _new_courses(running, dest, t0, v_max=v_max, a_max=a_max):
        for window in _durations(max_duration_s):
            if best is not None and max(t0 + window, new.t_end) >= best.t_end:
                break  # cannot arrive earlier than the best blend found
            b = Blend(running, new, t0, window)
            if _within(b, v_lim, a_lim, _SAMPLES) and _within(b, v_lim, a_lim, 5 * _SAMPLES):
                # (the denser check confirms the window that passed the coarse one) and a
                # hold from any instant must stop within HALT_CAP v / a at the same limit
                halt_s = halt_time(b, a_limit=a_lim)
                if halt_s <= HALT_CAP * v_max / a_max:
                    best = Blend(running, new, t0, window, halt_s)
                    break
    return best


@dataclass(frozen=True, slots=True)
class Transition:
    """How the swarm switches to new destinations at ``t0``: a blend, or braking first.

    ``motion`` is what to fly from ``t0``; when ``braked``, it is the running
    course braked to rest and ``then`` the new course departing from the stop.
    ``reason`` says why the swarm brakes (empty for a blend).
    """

    motion: Motion
    then: Course | None = None
    reason: str = ""

    @property
    def braked(self) -> bool:
        """True if the swarm stops before flying the new plan."""
        return self.then is not None

    @property
    def t_end(self) -> float:
        """When the swarm is at rest on the new destinations."""
        return self.then.t_end if self.then is not None else self.motion.t_end


def transition(
    running: Motion,
    dest: Mapping[int, Point],
    t0: float,
    *,
    v_max: float,
    a_max: float,
    v_limit: float | None = None,
    a_limit: float | None = None,
    max_duration_s: float = MAX_BLEND_S,
    flown_from: float | None = None,
) -> Transition | None:
    """Switch to ``dest`` at ``t0``: blend when that arrives no later than braking, else brake.

    A running course can always brake (:func:`brake`, then the new course from
    the stop); the blend must keep the limits and arrive no later than that,
    else the braked transition is returned with its reason. A running blend
    cannot brake: when no blend fits, the result is None (the caller lets the
    new destinations wait). ``flown_from`` is :func:`blend_into`'s: a blend
    decided ahead of ``t0`` keeps the windows still open when it is decided.

    Examples
    --------
    >>> old = course({0: (0.0, 0.0)}, {0: (300.0, 0.0)}, t_dep=0.0, v_max=12.0, a_max=2.0)
    >>> transition(old, {0: (320.0, 20.0)}, 15.0, v_max=12.0, a_max=2.0).braked
    False
    >>> tr = transition(old, {0: (-300.0, 0.0)}, 15.0, v_max=12.0, a_max=2.0)
    >>> tr.braked, tr.reason, tr.then.profile.t_dep
    (True, 'no blend within the limits arrives before braking would', 21.0)
    """
    settled = settle(running, t0)
    if isinstance(settled, Course):
        stop = brake(settled, t0)
        then = course(stop.final, dest, t_dep=stop.t_end, v_max=v_max, a_max=a_max)
        cap = min(max_duration_s, then.t_end - t0)
    else:
        cap = max_duration_s
    b = None
    if cap >= 0.5:
        b = blend_into(
            running,
            dest,
            t0,
            v_max=v_max,
            a_max=a_max,
            v_limit=v_limit,
            a_limit=a_limit,
            max_duration_s=cap,
            flown_from=flown_from,
        )
    if not isinstance(settled, Course):
        return None if b is None else Transition(b)
    if b is not None and b.t_end <= then.t_end:
        return Transition(b)
    return Transition(stop, then, "no blend within the limits arrives before braking would")


def _new_courses(
    running: Motion, dest: Mapping[int, Point], t0: float, *, v_max: float, a_max: float
) -> list[Course]:
    """The new plan from rest, and with a flying start that best matches the current velocities.

    The flying start's rate ``c`` (per second, common to all UAVs) minimises
    ``Σ |c L_i - v_i|²`` over the new legs ``L_i`` and current velocities
    ``v_i``; it is kept within ``v_max`` and the room to brake on the longest leg,
    and tried at a few fractions (a blend overshoots the faster of its two
    velocities a little, so the full match can break the speed limit).
    """
    ids, P, Vel, _ = sample(running, [t0])
    here = {u: (float(P[k, 0, 0]), float(P[k, 0, 1])) for k, u in enumerate(ids)}
    rest = course(here, dest, t_dep=t0, v_max=v_max, a_max=a_max)
    L = np.array([dest[u] for u in ids], dtype=float) - P[:, 0, :]
    longest = float(np.max(np.hypot(L[:, 0], L[:, 1]), initial=0.0))
    norm = float(np.sum(L * L))
    if longest <= 0 or norm <= 0:
        return [rest]
    rate = float(np.sum(L * Vel[:, 0, :])) / norm
    v0 = min(rate * longest, v_max, math.sqrt(2 * a_max * longest) * (1 - 1e-6))
    if v0 <= 0.1:
        return [rest]
    flying = [
        Course(here, dict(dest), Profile(t0, longest, v_max, a_max, v0=f * v0))
        for f in _FLYING_FRACTIONS
    ]
    return [*flying, rest]


def _within(b: Blend, v_lim: float, a_lim: float, samples: int) -> bool:
    """True if the blend's window keeps the speed limit and the acceleration limit with slack."""
    v, a = extremes(b, b.t0, b.t0 + b.duration_s, samples=samples)
    return v <= v_lim * (1 + 1e-9) and a <= a_lim * (1 - _SLACK)


def _durations(cap_s: float) -> list[float]:
    """The windows :func:`blend_into` tries: 0.5 s growing by 15 % up to ``cap_s``."""
    out: list[float] = []
    window = 0.5
    while window <= cap_s * (1 + 1e-12):
        out.append(window)
        window *= 1.15
    return out


def _point(x: Any, where: str) -> Point:
    if (
        not isinstance(x, list | tuple)
        or len(x) != 2
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in x)
    ):
        raise InfeasibleError(f"{where}: not a point: {x!r}")
    return (float(x[0]), float(x[1]))


def _num(d: Mapping[str, Any], key: str, where: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InfeasibleError(f"{where}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def _points(d: Mapping[str, Any], key: str, where: str) -> dict[int, Point]:
    v = d.get(key)
    if not isinstance(v, Mapping):
        raise InfeasibleError(f"{where}: {key!r} must map UAV ids to points")
    out: dict[int, Point] = {}
    for k, p in v.items():
        try:
            u = int(k)
        except (TypeError, ValueError):
            raise InfeasibleError(f"{where}: bad UAV id {k!r}") from None
        out[u] = _point(p, f"{where}.{key}[{k}]")
    return out


def motion_to_dict(motion: Motion) -> dict[str, Any]:
    """The JSON form of ``motion`` (UAV ids as string keys, points as pairs).

    Examples
    --------
    >>> c = course({0: (0.0, 0.0)}, {0: (10.0, 0.0)}, t_dep=1.0, v_max=10.0, a_max=2.0)
    >>> motion_to_dict(c)
    {'kind': 'course', 'start': {'0': [0.0, 0.0]}, 'dest': {'0': [10.0, 0.0]}, \
'profile': {'t_dep': 1.0, 'length': 10.0, 'v': 10.0, 'a': 2.0}}
    >>> motion_from_dict(motion_to_dict(brake(c, 2.0))) == brake(c, 2.0)
    True
    """
    if isinstance(motion, Course):
        p = motion.profile
        base = p.base if isinstance(p, Braked) else p
        prof: dict[str, Any] = {
            "t_dep": base.t_dep,
            "length": base.length,
            "v": base.v,
            "a": base.a,
        }
        if base.v0:
            prof["v0"] = base.v0
        if isinstance(p, Braked):
            prof["t_brake"] = p.t_brake
        return {
            "kind": "course",
            "start": {str(u): list(q) for u, q in motion.start.items()},
            "dest": {str(u): list(q) for u, q in motion.dest.items()},
            "profile": prof,
        }
    return {
        "kind": "blend",
        "old": motion_to_dict(motion.old),
        "new": motion_to_dict(motion.new),
        "t0": motion.t0,
        "duration_s": motion.duration_s,
    }


def motion_from_dict(d: Any) -> Motion:
    """Validate and rebuild a :func:`motion_to_dict` value; raises InfeasibleError when unusable.

    Examples
    --------
    >>> motion_from_dict({"kind": "blend"})
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: motion.old: not a motion object
    >>> motion_from_dict([1, 2])
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: motion: not a motion object
    """
    return _motion(d, "motion", 0)


def _motion(d: Any, where: str, depth: int) -> Motion:
    if not isinstance(d, Mapping) or d.get("kind") not in ("course", "blend"):
        raise InfeasibleError(f"{where}: not a motion object")
    if depth > _MAX_DEPTH:
        raise InfeasibleError(f"{where}: blends nested deeper than {_MAX_DEPTH}")
    if d["kind"] == "course":
        prof = d.get("profile")
        if not isinstance(prof, Mapping):
            raise InfeasibleError(f"{where}: 'profile' must be an object")
        t_dep, length, v, a = (
            _num(prof, k, f"{where}.profile") for k in ("t_dep", "length", "v", "a")
        )
        v0 = _num(prof, "v0", f"{where}.profile") if "v0" in prof else 0.0
        base = Profile(t_dep, length, v, a, v0)
        profile: Profile | Braked = (
            Braked(base, _num(prof, "t_brake", f"{where}.profile")) if "t_brake" in prof else base
        )
        return Course(_points(d, "start", where), _points(d, "dest", where), profile)
    old = _motion(d.get("old"), f"{where}.old", depth + 1)
    new = _motion(d.get("new"), f"{where}.new", _MAX_DEPTH)
    if not isinstance(new, Course):
        raise InfeasibleError(f"{where}.new: must be a course")
    return Blend(old, new, _num(d, "t0", where), _num(d, "duration_s", where))

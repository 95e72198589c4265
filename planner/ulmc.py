"""ULMC, Uniform Linear Motion Control: all UAVs leave together and arrive together (Alg. 3).

Every UAV flies a straight line from its start to its destination at its own
constant speed ``d_u / t_move``, where ``t_move`` is the longest minimum flight
time in the swarm and ``t_dep`` the latest earliest departure; both are the
maxima of the UAVs' bids. Then any two UAVs are at the same fraction
``s(t) = (t - t_dep) / t_move`` of their paths at every instant, so the distance
between them is a convex function of ``s`` and never exceeds the larger of its
values at the two ends (Theorem 4): a topology feasible at the start and at the
destinations is feasible throughout.

Real airframes cannot jump to a constant speed. Theorem 4 only needs every UAV
at the same fraction ``s(t)`` of its path, for *any* common ``s``, so the
agent flies :class:`Profile`: a trapezoid in ``s`` whose longest leg
accelerates at ``a``, cruises at ``v`` and brakes at ``a``; shorter legs
scale down, so no UAV exceeds either limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.errors import InfeasibleError
from planner.geometry import Point

__all__ = ["Braked", "MotionPlan", "Profile", "UlmcBid", "ulmc", "ulmc_bid"]


@dataclass(frozen=True, slots=True, order=True)
class UlmcBid:
    """One UAV's ULMC bid: its minimum flight time and earliest departure, in seconds."""

    t_move: float
    t_dep: float


def ulmc_bid(start: Point, dest: Point, v_max: float, earliest_departure: float) -> UlmcBid:
    """The bid of one UAV (Alg. 3 line 2).

    Examples
    --------
    >>> ulmc_bid((0.0, 0.0), (30.0, 40.0), 20.0, 1.5)
    UlmcBid(t_move=2.5, t_dep=1.5)
    """
    if not (v_max > 0 and math.isfinite(v_max)):
        raise InfeasibleError(f"maximum speed must be positive and finite, got {v_max}")
    return UlmcBid(math.hypot(dest[0] - start[0], dest[1] - start[1]) / v_max, earliest_departure)


@dataclass(frozen=True, slots=True)
class MotionPlan:
    """A ULMC plan: common departure ``t_dep``, common duration ``t_move``, starts and ends."""

    t_dep: float
    t_move: float
    start: Mapping[int, Point]
    dest: Mapping[int, Point]

    @property
    def t_end(self) -> float:
        """Arrival time of every UAV."""
        return self.t_dep + self.t_move

    def progress(self, t: float) -> float:
        """The common path fraction ``s(t)`` in [0, 1]."""
        if self.t_move <= 0 or t >= self.t_end:
            return 1.0
        return max(0.0, (t - self.t_dep) / self.t_move)

    def speed(self, uav: int) -> float:
        """The constant ground speed of ``uav`` in m/s."""
        if self.t_move <= 0:
            return 0.0
        a, b = self.start[uav], self.dest[uav]
        return math.hypot(b[0] - a[0], b[1] - a[1]) / self.t_move

    def position(self, uav: int, t: float) -> Point:
        """Where ``uav`` is at time ``t``.

        Examples
        --------
        >>> m = ulmc({0: (0.0, 0.0), 1: (0.0, 10.0)}, {0: (40.0, 0.0), 1: (10.0, 10.0)}, v_max=20.0)
        >>> m.t_move, m.position(0, 1.0), m.position(1, 1.0), m.speed(1)
        (2.0, (20.0, 0.0), (5.0, 10.0), 5.0)
        """
        s = self.progress(t)
        a, b = self.start[uav], self.dest[uav]
        return (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))

    def positions(self, t: float) -> dict[int, Point]:
        """Every UAV's position at time ``t``."""
        return {u: self.position(u, t) for u in self.start}


def ulmc(
    start: Mapping[int, Point],
    dest: Mapping[int, Point],
    *,
    v_max: float | Mapping[int, float],
    t_dep: float | Mapping[int, float] = 0.0,
) -> MotionPlan:
    """ULMC (Alg. 3): the winning bids give the common departure and duration.

    ``v_max`` and ``t_dep`` are one value for all or one per UAV (the UAVs'
    own maximum speeds and earliest departures).

    Examples
    --------
    >>> ulmc({0: (0.0, 0.0)}, {0: (0.0, 0.0)}, v_max=20.0).t_move
    0.0
    >>> ulmc({}, {}, v_max=20.0, t_dep=3.0).t_end
    3.0
    """
    if set(start) != set(dest):
        raise InfeasibleError("start and destination name different UAVs")
    bids = []
    for u in start:
        v = v_max[u] if isinstance(v_max, Mapping) else v_max
        dep = t_dep[u] if isinstance(t_dep, Mapping) else t_dep
        bids.append(ulmc_bid(start[u], dest[u], v, dep))
    default_dep = 0.0 if isinstance(t_dep, Mapping) else float(t_dep)
    t_move = max((b.t_move for b in bids), default=0.0)
    departure = max((b.t_dep for b in bids), default=default_dep)
    return MotionPlan(departure, t_move, dict(start), dict(dest))


Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Profile:
    """The common progress ``s(t)`` of a plan, flown with bounded acceleration.

    Parameters
    ----------
    t_dep : float
        Common departure time.
    length : float
        Length of the longest leg in metres (``t_move * v`` of the ULMC bids).
    v, a : float
        Cruise speed (m/s) and acceleration (m/s²) of the longest leg.
    v0 : float
        Speed of the longest leg at departure (m/s), default 0 (from rest).
        A flying start (used by :mod:`planner.blend`, whose blend hides the
        jump) needs room to brake: ``v0² <= 2 a length``.

    Examples
    --------
    >>> p = Profile(10.0, 100.0, 10.0, 2.0)
    >>> p.duration, p.progress(10.0), p.progress(12.5), p.progress(25.0)
    (15.0, (0.0, 0.0), (0.0625, 0.05), (1.0, 0.0))
    >>> Profile(0.0, 0.0, 10.0, 2.0).progress(0.0)
    (1.0, 0.0)
    >>> f = Profile(0.0, 100.0, 10.0, 2.0, v0=6.0)  # a flying start at 6 m/s
    >>> f.duration, f.progress(1.0), f.progress(14.0)
    (12.9, (0.07, 0.08), (1.0, 0.0))
    >>> Profile(0.0, 1.0, 10.0, 2.0, v0=6.0)
    Traceback (most recent call last):
    ...
    planner.errors.InfeasibleError: profile cannot brake from v0 = 6 m/s within 1 m
    """

    t_dep: float
    length: float
    v: float
    a: float
    v0: float = 0.0

    def __post_init__(self) -> None:
        if not (self.v > 0 and self.a > 0 and self.length >= 0):
            raise InfeasibleError("profile needs v > 0, a > 0 and a non-negative length")
        if not (0 <= self.v0 <= self.v):
            raise InfeasibleError(f"profile start speed {self.v0} outside [0, v = {self.v}]")
        if self.v0 * self.v0 > 2 * self.a * self.length * (1 + 1e-9):
            raise InfeasibleError(
                f"profile cannot brake from v0 = {self.v0:g} m/s within {self.length:g} m"
            )

    @property
    def _peak(self) -> float:
        return min(self.v, math.sqrt(self.length * self.a + 0.5 * self.v0 * self.v0))

    @property
    def duration(self) -> float:
        """Time from departure to arrival, in seconds."""
        if self.length <= 0:
            return 0.0
        vp, v0 = self._peak, self.v0
        return self.length / vp + vp / self.a - v0 * (1 - v0 / (2 * vp)) / self.a

    @property
    def t_end(self) -> float:
        """Arrival time."""
        return self.t_dep + self.duration

    def progress(self, t: float) -> tuple[float, float]:
        """``(s, ds/dt)`` at time ``t``: the path fraction and its rate, per second."""
        if self.length <= 0 or t >= self.t_end:
            return (1.0, 0.0)
        tau = t - self.t_dep
        if tau <= 0:
            return (0.0, 0.0)
        vp, a, d, v0 = self._peak, self.a, self.length, self.v0
        t_ramp = (vp - v0) / a
        if tau < t_ramp:
            x, v = v0 * tau + 0.5 * a * tau * tau, v0 + a * tau
        elif tau <= self.duration - vp / a:
            x, v = 0.5 * (vp + v0) * t_ramp + vp * (tau - t_ramp), vp
        else:
            rest = self.duration - tau
            x, v = d - 0.5 * a * rest * rest, a * rest
        return (min(1.0, x / d), v / d)

    def acceleration(self, t: float) -> float:
        """``d²s/dt²`` at time ``t``, per second squared (0 at rest and while cruising).

        Examples
        --------
        >>> p = Profile(10.0, 100.0, 10.0, 2.0)
        >>> p.acceleration(9.0), p.acceleration(11.0), p.acceleration(15.0), p.acceleration(24.0)
        (0.0, 0.02, 0.0, -0.02)
        >>> Profile(0.0, 0.0, 10.0, 2.0).acceleration(0.0)
        0.0
        """
        if self.length <= 0 or t >= self.t_end:
            return 0.0
        tau = t - self.t_dep
        if tau <= 0:
            return 0.0
        vp = self._peak
        if tau < (vp - self.v0) / self.a:
            return self.a / self.length
        if tau <= self.duration - vp / self.a:
            return 0.0
        return -self.a / self.length

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array, Array]:
        """``(s, ds/dt, d²s/dt²)`` at each of the times ``t``: :meth:`progress` and
        :meth:`acceleration` at many times at once (a halt is sampled densely, every tick).

        Examples
        --------
        >>> s, rate, acc = Profile(10.0, 100.0, 10.0, 2.0).evaluate([9.0, 12.5, 24.0, 30.0])
        >>> s.tolist(), rate.tolist(), acc.tolist()
        ([0.0, 0.0625, 0.99, 1.0], [0.0, 0.05, 0.02, 0.0], [0.0, 0.02, -0.02, 0.0])
        """
        t = np.asarray(t, dtype=float)
        if self.length <= 0:
            return np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
        vp, a, d, v0, dur = self._peak, self.a, self.length, self.v0, self.duration
        tau = t - self.t_dep
        t_ramp = (vp - v0) / a
        rest = dur - tau
        ramp = tau < t_ramp
        cruise = ~ramp & (tau <= dur - vp / a)
        cruised = 0.5 * (vp + v0) * t_ramp + vp * (tau - t_ramp)
        braking = d - 0.5 * a * rest * rest
        x = np.where(ramp, v0 * tau + 0.5 * a * tau * tau, np.where(cruise, cruised, braking))
        v = np.where(ramp, v0 + a * tau, np.where(cruise, vp, a * rest))
        acc = np.where(ramp, a / d, np.where(cruise, 0.0, -a / d))
        done, still = t >= self.t_end, tau <= 0
        idle = done | still
        s = np.where(done, 1.0, np.where(still, 0.0, np.minimum(1.0, x / d)))
        return s, np.where(idle, 0.0, v / d), np.where(idle, 0.0, acc)


@dataclass(frozen=True, slots=True)
class Braked:
    """A :class:`Profile` that brakes to a stop at time ``t_brake``, at the profile's acceleration.

    Every UAV on the plan brakes together along its own line, so the common
    ``s`` stays common and Theorem 4 still holds. Used to stop a plan before
    a new one starts (parallel coverage, holds): both join at rest.

    Examples
    --------
    >>> b = Braked(Profile(0.0, 100.0, 10.0, 2.0), 7.5)  # cruising at 10 m/s at 7.5 s
    >>> b.s_stop, b.t_end, b.progress(20.0)
    (0.75, 12.5, (0.75, 0.0))
    >>> Braked(Profile(0.0, 100.0, 10.0, 2.0), 20.0).s_stop  # already arrived
    1.0
    """

    base: Profile
    t_brake: float

    @property
    def _start(self) -> tuple[float, float]:
        return self.base.progress(self.t_brake)

    @property
    def s_stop(self) -> float:
        """Where on the path every UAV comes to rest."""
        s, rate = self._start
        if rate <= 0:
            return s
        a_s = self.base.a / self.base.length
        return min(1.0, s + rate * rate / (2 * a_s))

    @property
    def t_end(self) -> float:
        """When every UAV is at rest."""
        _, rate = self._start
        if rate <= 0:
            return min(self.t_brake, self.base.t_end)
        return self.t_brake + rate / (self.base.a / self.base.length)

    @property
    def t_dep(self) -> float:
        """The departure of the braked plan."""
        return self.base.t_dep

    def progress(self, t: float) -> tuple[float, float]:
        """``(s, ds/dt)`` at time ``t``."""
        if t <= self.t_brake:
            return self.base.progress(t)
        s0, rate = self._start
        if rate <= 0 or t >= self.t_end:
            return (self.s_stop, 0.0)
        a_s = self.base.a / self.base.length
        dt = t - self.t_brake
        return (min(1.0, s0 + rate * dt - 0.5 * a_s * dt * dt), rate - a_s * dt)

    def acceleration(self, t: float) -> float:
        """``d²s/dt²`` at time ``t``: the base profile's until ``t_brake``, then braking.

        Examples
        --------
        >>> b = Braked(Profile(0.0, 100.0, 10.0, 2.0), 7.5)
        >>> b.acceleration(1.0), b.acceleration(8.0), b.acceleration(13.0)
        (0.02, -0.02, 0.0)
        """
        if t <= self.t_brake:
            return self.base.acceleration(t)
        _, rate = self._start
        if rate <= 0 or t >= self.t_end:
            return 0.0
        return -self.base.a / self.base.length

    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array, Array]:
        """``(s, ds/dt, d²s/dt²)`` at each of the times ``t`` (:meth:`Profile.evaluate`).

        Examples
        --------
        >>> b = Braked(Profile(0.0, 100.0, 10.0, 2.0), 7.5)
        >>> s, rate, acc = b.evaluate([1.0, 8.0, 13.0])
        >>> s.tolist() == [b.progress(t)[0] for t in (1.0, 8.0, 13.0)], acc.tolist()
        (True, [0.02, -0.02, 0.0])
        """
        t = np.asarray(t, dtype=float)
        s, rate, acc = self.base.evaluate(t)
        s0, r0 = self._start
        a_s = self.base.a / self.base.length if self.base.length > 0 else 0.0
        dt = t - self.t_brake
        stopped = (t >= self.t_end) | (r0 <= 0)
        sb = np.where(stopped, self.s_stop, np.minimum(1.0, s0 + r0 * dt - 0.5 * a_s * dt * dt))
        after = t > self.t_brake
        return (
            np.where(after, sb, s),
            np.where(after, np.where(stopped, 0.0, r0 - a_s * dt), rate),
            np.where(after, np.where(stopped, 0.0, -a_s), acc),
        )

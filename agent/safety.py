"""The safety monitor: will this UAV's Ẽ edges, as the autopilots report them, stay within range?

Pure: it takes positions, velocities, report times and the neighbours to
watch (the topology in force changes with the swarm's decisions), and returns
the edges to alarm on. Comparing today's length with ``r_c - guard_m`` alarms
too late for a UAV flying at speed: it needs ``v² / 2a`` metres to stop. So,
given ``a_max``, the monitor predicts each edge until both ends are at rest:

* each end may keep its reported speed, or the two may both speed up (to
  ``v_max``) along their velocities, for each end's *delay*; the edge is
  judged on both (speeding up alone would hide the edge a slower trailing end
  opens in co-directional flight):
  the age of its report, plus one control period in which the alarm turns
  into a brake command, plus one more until the next check (so an edge that
  passes this check is still safe if it alarms at the next one), plus the
  autopilot's tracking lag (a vehicle runs behind its setpoint and stops
  where the setpoint stops), plus the network latency for the neighbour, who
  brakes when it hears the alarm;
* then it brakes along its velocity, at ``a_max`` (or, on a common profile
  whose fastest leg flies at ``profile_speed_m_s`` now, as gently as that
  profile brakes: every UAV then stops after the same time);
* an end at rest may start off in any direction: a pad of ``a_max · delay²``.

The edge alarms when the longest length along that predicted motion passes
``r_c - guard_m``. While a plan runs, pass its lead's current speed and what
the lead has left of its leg (an end on the plan stops at its destination at
the latest; this trusts the neighbour to fly the same plan, as every decision
makes it: one that leaves it is the mode-loss alarm's business): a hold
brakes every leg on the common profile, which keeps the plan's shape, while
braking each UAV at ``a_max`` would not (a slow leg stops sooner), so without
it the monitor can alarm on a sound plan whose edges end near ``r_c -
margin_m``. Without ``a_max`` the monitor compares only today's length
(the old behaviour).

On a planned motion (a blend's curved path, issue 15) a straight line is the
wrong model: a hold halts each UAV along its planned path. When the node
passes each end's plan (``own_plan``, ``plans``: this UAV's leg and the
neighbours' legs of the committed motion, anything with ``setpoint``,
``track`` and ``braked`` like :class:`agent.protocol.Leg`), the edge is
judged on both ends' *planned halts* from their delays (the plan braked as a
hold brakes it, sampled over the halt with a bound on what falls between
samples) plus each end's *deviation* from its plan: how far the vehicle,
flying on from its report with whatever acceleration it has (up to its
autopilot's limit, whatever the plan does), gets from its plan (at the time
shift, up to twice the tracking lag, that fits best) by its halt, plus what
taking out its velocity mismatch then adds. By the triangle inequality,
``|q_i - q_j| <= |p_i - p_j| + dev_i + dev_j``. A neighbour already halting
says since when (``State.halt_t``), and the node passes that halt as its plan:
the halt it flies, never one guessed from its report (a halt guessed from a
slow report could have begun before the motion did, and end elsewhere; one
guessed a little late ends a few metres on). An end further than
``plan_trust_m`` from every fit is judged by the straight-line model too, and
the longer prediction counts. A report is stamped when its position came
from the autopilot (:meth:`agent.flight.Flight.fix`), so its age is its
position's.

A neighbour whose report is older than ``stale_s`` is not
judged (its silence is the liveliness layer's business). A report with a
non-finite number, or so far away that the distance overflows, is ignored and
counted in :attr:`SafetyMonitor.ignored` (the messages layer refuses such
reports on receipt; this is the last line): the monitor never raises on any
report. Each edge alarms at most once per ``repeat_s`` while it stays long.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner import Point
from planner.blend import A_HEADROOM

__all__ = ["Planned", "SafetyMonitor"]

Velocity = tuple[float, float]
"""East and north velocity, m/s."""

_SAMPLES = 16
"""Points sampled along each braking trajectory (plus its ends)."""

_HALT_STEP_S = 0.25
"""Longest step between the samples of a planned halt (see :meth:`SafetyMonitor.on_plan`)."""

_MAX_HALT_SAMPLES = 96
"""Most samples of one planned halt (a longer halt gets longer steps, and a larger bound)."""

_SHIFTS = 9
"""Time shifts tried, from 0 to twice the tracking lag, when matching a report to its plan
(1/16 s apart at the default lag: on the mock a report sits 0.02–0.26 s behind its plan)."""

_VEHICLE_ACCEL = 1.5
"""The most a vehicle accelerates, in ``a_max`` (PX4's ``MPC_ACC_HOR`` 3 m/s² at the default
2 m/s²): what it may do off its plan between its report and its halt, whatever the plan does."""

Array = npt.NDArray[np.float64]
_Tracks = dict[tuple[float, int], tuple[Array, Array]]
_Fit = tuple["Planned", float, float, float, float]
"""A fitted end: reference, time shift, deviation, distance off the plan, velocity mismatch."""


class Planned(Protocol):
    """One UAV's planned motion, as :class:`agent.protocol.Leg` gives it."""

    def setpoint(self, t: float) -> tuple[Point, Point]:
        """Position and velocity at time ``t``."""
        ...

    def track(self, ts: npt.ArrayLike) -> tuple[Array, Array]:
        """Positions and velocities at the times ``ts`` (arrays of shape ``(n, 2)``)."""
        ...

    def braked(self, t: float) -> Planned:
        """The motion halted from ``t`` on, as a hold halts it."""
        ...

    @property
    def t_end(self) -> float:
        """When the motion is at rest."""
        ...


class SafetyMonitor:
    """Watches the edges of one UAV.

    Parameters
    ----------
    r_c, guard_m
        An edge alarms past ``r_c - guard_m``.
    stale_s
        Reports older than this are not judged.
    repeat_s
        An edge that stays long alarms again after this long.
    a_max
        Braking deceleration in m/s² (the swarm's ``a_max``); None compares
        only the current length.
    period_s
        The control period (``1 / setpoint_hz``).
    latency_s
        How long an alarm takes to reach the neighbour.
    lag_s
        The autopilot's tracking lag: a vehicle runs about its speed times
        this behind its setpoint, and stops where the setpoint stops (the
        mock's velocity loop: 1 / 4 s).
    v_max
        The swarm's cruise speed: a UAV may speed up through its delay up to
        this (on a common profile, up to its leg's share of it); None: no
        speeding up, each end keeps its reported speed until it brakes.
    plan_trust_m
        An end whose report is further than this from its plan (at the best
        time shift) is judged by the straight-line model too, the longer of
        the two counting (its plan's bound still holds, by the triangle
        inequality, but so far off, how it halts is less sure).
    """

    def __init__(
        self,
        *,
        r_c: float,
        guard_m: float,
        stale_s: float = 1.0,
        repeat_s: float = 1.0,
        a_max: float | None = None,
        period_s: float = 0.05,
        latency_s: float = 0.05,
        lag_s: float = 0.25,
        v_max: float | None = None,
        plan_trust_m: float = 5.0,
    ) -> None:
        if a_max is not None and not (math.isfinite(a_max) and a_max > 0):
            raise ValueError(f"a_max must be a positive number, got {a_max!r}")
        self.limit = r_c - guard_m
        self.stale_s = stale_s
        self.repeat_s = repeat_s
        self.a_max = a_max
        self.period_s = period_s
        self.latency_s = latency_s
        self.lag_s = lag_s
        self.v_max = v_max
        self.plan_trust_m = plan_trust_m
        self.ignored: dict[int, int] = {}
        """Reports ignored as non-finite or out of any range, by neighbour."""
        self.why: dict[int, str] = {}
        """For each neighbour alarmed on, what judged the edge (for the alarm's log line)."""
        self._last_alarm: dict[int, float] = {}
        self._own_age_s = 0.0
        self._model = "today's length"
        self._parts = ""
        self._own: tuple[tuple[float, ...], Planned, _Fit, _Tracks] | None = None
        self._off_plan = False
        """Whether an end was further than ``plan_trust_m`` from its plan at the last bound."""
        """This UAV's fit, halt and sampled halts at the last check (shared by its edges)."""

    def check(
        self,
        own: Point,
        reports: Mapping[int, tuple[Point, float] | tuple[Point, float, Velocity]],
        now: float,
        neighbors: Iterable[int],
        *,
        own_velocity: Velocity = (0.0, 0.0),
        profile_speed_m_s: float | None = None,
        profile_left_m: float | None = None,
        own_plan: Planned | None = None,
        plans: Mapping[int, Planned] | None = None,
        own_t: float | None = None,
    ) -> list[tuple[int, float]]:
        """Edges to ``neighbors`` to alarm on now, as ``(neighbour, current length)``.

        ``own_t`` is when ``own`` was measured (the telemetry's time; None:
        now): its age counts into this UAV's delay, as a report's does.

        ``reports`` maps a neighbour to ``(position, report time)`` or
        ``(position, report time, velocity)``; a missing velocity (or a
        non-finite own velocity) counts as at rest. A non-finite own position
        or time judges nothing. With ``own_plan`` and a neighbour's plan in
        ``plans``, that edge is judged on the planned halts
        (:meth:`on_plan`) while both ends fit their plans.

        Examples
        --------
        >>> m = SafetyMonitor(r_c=70.0, guard_m=1.0)
        >>> m.check((0.0, 0.0), {1: ((69.5, 0.0), 10.0), 2: ((0.0, 10.0), 10.0)}, 10.0, [1, 2])
        [(1, 69.5)]
        >>> m.check((0.0, 0.0), {1: ((69.5, 0.0), 10.2)}, 10.2, [1])  # already alarmed
        []
        >>> m.check((0.0, 0.0), {1: ((90.0, 0.0), 1.0)}, 12.0, [1])  # stale report
        []
        >>> m.check((0.0, 0.0), {3: ((90.0, 0.0), 12.0)}, 12.0, [])  # not an edge (any more)
        []
        >>> m.check((0.0, 0.0), {1: ((1.7e308, 1.7e308), 13.0)}, 13.0, [1]), m.ignored
        ([], {1: 1})

        With ``a_max``, a neighbour 60 m away flying off at 8 m/s alarms now:
        it needs 21 m to stop at 1.5 m/s².

        >>> p = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=1.5)
        >>> p.check((0.0, 0.0), {1: ((60.0, 0.0), 10.0, (8.0, 0.0))}, 10.1, [1])
        [(1, 60.0)]
        >>> p.check((0.0, 0.0), {2: ((60.0, 0.0), 10.0, (8.0, 0.0))}, 10.1, [2],
        ...         own_velocity=(8.0, 0.0))  # flying in formation: no alarm
        []
        """
        out: list[tuple[int, float]] = []
        try:
            ok = all(math.isfinite(c) for c in (own[0], own[1], now))
            fast = all(math.isfinite(c) for c in own_velocity)
        except (TypeError, IndexError):
            ok = fast = False
        if not ok:
            return out  # we do not know where we are: nothing to judge (the flight layer holds)
        if not fast:
            own_velocity = (0.0, 0.0)  # no velocity yet: judge the length, at rest
        age = 0.0 if own_t is None else now - own_t
        self._own_age_s = min(age, self.stale_s) if age > 0 else 0.0  # (NaN: 0)
        for v in neighbors:
            rep = reports.get(v)
            if rep is None:
                continue
            plan = None if own_plan is None or plans is None else plans.get(v)
            try:
                length = self._judge(
                    own,
                    own_velocity,
                    rep,
                    now,
                    (profile_speed_m_s, profile_left_m),
                    None if plan is None or own_plan is None else (own_plan, plan),
                )
            except (TypeError, ValueError, OverflowError, IndexError):
                length = None
            if length is None:
                self.ignored[v] = self.ignored.get(v, 0) + 1
                continue
            current, predicted = length
            if current is None:  # stale
                continue
            if (
                max(current, predicted) > self.limit
                and now - self._last_alarm.get(v, -math.inf) >= self.repeat_s
            ):
                self._last_alarm[v] = now
                self.why[v] = f"predicted {predicted:.1f} m by {self._model}"
                out.append((v, current))
        return out

    def _judge(
        self,
        own: Point,
        own_v: Velocity,
        rep: tuple[Point, float] | tuple[Point, float, Velocity],
        now: float,
        profile: tuple[float | None, float | None],
        plans: tuple[Planned, Planned] | None = None,
    ) -> tuple[float | None, float] | None:
        """(current length or None if stale, predicted longest length), or None for a bad report."""
        w = rep[2] if len(rep) > 2 else (0.0, 0.0)  # type: ignore[misc]
        here = (float(own[0]), float(own[1]), float(own_v[0]), float(own_v[1]))
        there = (float(rep[0][0]), float(rep[0][1]), float(w[0]), float(w[1]))
        t = float(rep[1])
        if not all(math.isfinite(x) for x in (*here, *there, t, now)):
            return None
        current = math.dist(here[:2], there[:2])
        if not math.isfinite(current):
            return None
        age = now - t
        if age > self.stale_s:
            return None, current
        if self.a_max is None:
            self._model = "today's length"
            return current, current
        on_plan = None
        if plans is not None:
            on_plan = self.on_plan(
                here[:2],
                here[2:],
                plans[0],
                there[:2],
                there[2:],
                plans[1],
                now=now,
                t_rep=t,
                own_age_s=self._own_age_s,
            )
        if on_plan is not None and not self._off_plan:
            self._model = f"the planned halts ({self._parts})"
            return current, on_plan
        self._model = "straight-line braking" + (" (off its plan)" if plans else "")
        if on_plan is not None:
            self._model += f", or the planned halts ({self._parts})"
        predicted = self.predict(
            here[:2],
            here[2:],
            there[:2],
            there[2:],
            age_s=max(0.0, age),
            profile_speed_m_s=profile[0],
            profile_left_m=profile[1],
            own_age_s=self._own_age_s,
        )
        if not math.isfinite(predicted):
            return None
        return current, max(predicted, on_plan or 0.0)

    def on_plan(
        self,
        own: Point,
        own_v: Velocity,
        own_plan: Planned,
        peer: Point,
        peer_v: Velocity,
        peer_plan: Planned,
        *,
        now: float,
        t_rep: float,
        own_age_s: float = 0.0,
    ) -> float | None:
        """The longest the edge gets when both ends halt their plans after their delays.

        Each end's delay is as in :meth:`predict` but for the tracking lag,
        which the time shift models (ours: two control periods; the
        neighbour's: its report's age and the latency on top). Each end is
        its plan at a time shift ``tau`` (the one, up to twice the tracking
        lag, that gives the least deviation) plus a deviation
        (:meth:`deviation`: how far the vehicle, flying on from its report
        with any acceleration it has, gets from its plan by its halt, plus
        what it takes to take out its velocity mismatch then at ``a_max``);
        from then on it tracks the halted plan as it tracked the plan. The halted
        edge is sampled at most :data:`_HALT_STEP_S` apart, from now until both
        ends rest, and bounded between samples by each sample's length and
        its first-order extrapolation plus ``A h² / 2`` (``A``: the two halts'
        largest relative acceleration). Returns that bound plus both
        deviations (None without ``a_max``); when an end is further than
        ``plan_trust_m`` from its plan, :attr:`_off_plan` is set (the caller
        takes the longer of this and :meth:`predict`).

        Examples
        --------
        Two UAVs 60 m apart on parallel legs east at 10 m/s (a common
        profile): the edge stays 60 m however they halt, plus the deviations
        (0.6 m here on ideal reports: what the vehicles may do over their delays):

        >>> from agent.protocol import Leg
        >>> from planner.ulmc import Profile
        >>> prof = Profile(0.0, 300.0, 10.0, 2.0)
        >>> a, b = Leg((0.0, 0.0), (300.0, 0.0), prof), Leg((0.0, 60.0), (300.0, 60.0), prof)
        >>> m = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=2.0)
        >>> pa, va = a.setpoint(15.0)
        >>> pb, vb = b.setpoint(14.9)
        >>> round(m.on_plan(pa, va, a, pb, vb, b, now=15.0, t_rep=14.9), 1)
        60.6

        Reported 8 m off its leg, an end adds those 8 m, and is off its plan
        (``plan_trust_m``): the caller judges the straight line too.

        >>> round(m.on_plan((pa[0], pa[1] - 8.0), va, a, pb, vb, b, now=15.0, t_rep=14.9), 1)
        68.6
        >>> m._off_plan
        True
        """
        a = self.a_max
        if a is None:
            return None
        # the tracking lag is the fitted time shift (the vehicle flies its plan ``tau`` late
        # and stops where its halted setpoint stops), so the delays count the control periods
        lag = 2 * self.period_s
        delays = (own_age_s + lag, max(0.0, now - t_rep) + self.latency_s + lag)
        key = (id(own_plan), now, own_age_s, *own, *own_v)
        if self._own is None or self._own[0] != key:  # (the same for every neighbour)
            fit = self._fit(own_plan, own, own_v, now - own_age_s, delays[0])
            own_halt = (fit[0].braked(now + lag), *fit[1:])
            self._own = (key, own_plan, own_halt, {})
        mine, tracks = self._own[2], self._own[3]
        theirs = self._fit(peer_plan, peer, peer_v, t_rep, delays[1])
        self._off_plan = not max(mine[3], theirs[3]) <= self.plan_trust_m
        halts = (mine[0], theirs[0].braked(t_rep + delays[1]))
        shifts = (mine[1], theirs[1])
        t_stop = max(h.t_end + tau for h, tau in zip(halts, shifts, strict=True))
        span = min(max(0.0, t_stop - now), 600.0)
        n = min(_MAX_HALT_SAMPLES, max(2, math.ceil(span / _HALT_STEP_S) + 1))
        ts = now + np.linspace(0.0, span, n)
        h = span / (n - 1)
        if (span, n) not in tracks:
            tracks[(span, n)] = halts[0].track(ts - shifts[0])
        Po, Vo = tracks[(span, n)]
        Pn, Vn = halts[1].track(ts - shifts[1])
        d, dv = Pn - Po, Vn - Vo
        ends = np.hypot(d[:, 0], d[:, 1])
        ahead = d[:-1] + h * dv[:-1]
        longest = max(float(np.max(ends)), float(np.max(np.hypot(ahead[:, 0], ahead[:, 1]))))
        between = 2 * (1 + A_HEADROOM) * a * h * h / 2
        self._parts = (
            f"halted edge {longest:.1f} m, deviations {mine[2]:.1f} + {theirs[2]:.1f} m "
            f"(off the plan {mine[3]:.1f} / {theirs[3]:.1f} m, velocity mismatches "
            f"{mine[4]:.1f} / {theirs[4]:.1f} m/s, time shifts {shifts[0]:.2f} / "
            f"{shifts[1]:.2f} s, reports {own_age_s:.2f} / {now - t_rep:.2f} s old)"
        )
        return longest + between + mine[2] + theirs[2]

    def _fit(self, plan: Planned, p: Point, v: Velocity, t: float, delay: float) -> _Fit:
        """The time shift that fits a report to its plan (the motion it flies, halt included).

        Returns ``(plan, shift, deviation by the end of the delay, distance
        off the plan, velocity mismatch)``. The deviation is :meth:`deviation`'s, at the shift
        (of :data:`_SHIFTS`, from 0 to twice the tracking lag) that makes it least.
        """
        assert self.a_max is not None
        taus = np.linspace(0.0, 2 * self.lag_s, _SHIFTS)
        dev, off, slip = self.deviation(plan, p, v, t, delay, taus)
        k = int(np.argmin(dev))
        return plan, float(taus[k]), float(dev[k]), float(off[k]), float(slip[k])

    def deviation(
        self, ref: Planned, p: Point, v: Velocity, t: float, delay: float, taus: Array
    ) -> tuple[Array, Array, Array]:
        """How far a vehicle reported at ``p``, ``v`` at ``t`` may get from ``ref`` (late by each
        of ``taus``) until its halt, ``delay`` seconds on, has taken out its velocity mismatch.

        The vehicle is the unknown, not its plan: until its halt it flies
        ``p + v s`` plus anything its acceleration (at most
        :data:`_VEHICLE_ACCEL` ``a_max``) adds, ``a_v s² / 2``, while its
        reference is where the plan puts it, sampled at ``s`` = 0, ``delay / 2``
        and ``delay`` (between samples the gap bends by at most the plan's
        acceleration, ``(1 + A_HEADROOM) a_max``: ``A h² / 8``). By its halt its
        velocity is off its reference's by at most the mismatch then plus
        ``a_v delay``, which it takes that squared over ``2 a_max`` metres to
        take out while it tracks its halted setpoint. Returns, per shift, that
        deviation, the report's distance from its reference and its velocity
        mismatch (both at the report's time).

        Examples
        --------
        A report exactly on a straight cruise at 10 m/s: what is left is the
        vehicle's freedom over its delay (0.2 s):

        >>> from agent.protocol import Leg
        >>> from planner.ulmc import Profile
        >>> leg = Leg((0.0, 0.0), (300.0, 0.0), Profile(0.0, 300.0, 10.0, 2.0))
        >>> m = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=2.0)
        >>> dev, off, slip = m.deviation(leg, (100.0, 0.0), (10.0, 0.0), 12.5, 0.2, np.zeros(1))
        >>> round(float(dev[0]), 3), float(off[0]), float(slip[0])
        (0.156, 0.0, 0.0)
        """
        assert self.a_max is not None
        a, a_v = self.a_max, _VEHICLE_ACCEL * self.a_max
        n = len(taus)
        steps = np.array([0.0, delay / 2, delay])
        ts = (t + steps[None, :] - taus[:, None]).reshape(-1)
        P, V = ref.track(ts)
        P, V = P.reshape(n, 3, 2), V.reshape(n, 3, 2)
        here, vel = np.asarray(p, dtype=float), np.asarray(v, dtype=float)
        flown = here[None, None, :] + steps[None, :, None] * vel[None, None, :]
        gap = np.hypot(*(flown - P).transpose(2, 0, 1))
        bend = (1 + A_HEADROOM) * a * (delay / 2) ** 2 / 8
        free = gap.max(axis=1) + bend + a_v * delay * delay / 2
        late = np.hypot(*(vel[None, :] - V[:, 2]).T) + a_v * delay
        slip = np.hypot(*(vel[None, :] - V[:, 0]).T)
        return free + late * late / (2 * a), gap[:, 0], slip

    def predict(
        self,
        own: Point,
        own_v: Velocity,
        peer: Point,
        peer_v: Velocity,
        *,
        age_s: float,
        profile_speed_m_s: float | None = None,
        profile_left_m: float | None = None,
        own_age_s: float = 0.0,
    ) -> float:
        """The longest the edge gets until both ends are at rest, braking after their delays.

        ``peer`` is the neighbour's position ``age_s`` ago; ``own`` is ours ``own_age_s`` ago.

        Examples
        --------
        >>> m = SafetyMonitor(
        ...     r_c=70.0, guard_m=1.0, a_max=2.0, period_s=0.0, latency_s=0.0, lag_s=0.0
        ... )
        >>> m.predict((0.0, 0.0), (0.0, 0.0), (50.0, 0.0), (4.0, 0.0), age_s=0.0)
        54.0
        >>> m.predict((0.0, 0.0), (-4.0, 0.0), (50.0, 0.0), (4.0, 0.0), age_s=0.0)
        58.0
        """
        if self.a_max is None:
            return math.dist(own, peer)
        a = self.a_max
        if profile_speed_m_s is not None and not math.isfinite(profile_speed_m_s):
            profile_speed_m_s = None
        if not profile_speed_m_s or profile_left_m is None or not profile_left_m >= 0:
            profile_left_m = None  # no plan in motion: nothing bounds how far an end goes
        lag = self.lag_s + 2 * self.period_s
        plan = (profile_speed_m_s, profile_left_m)
        # the ends speed up (a plan's ramp: every leg its share) or keep their speeds: the
        # edge is longest at one of the two, which both need judging (a trailing end
        # speeding up shortens the edge, so speeding up alone hides co-directional flight
        # opening it); one end speeding up alone has left the swarm's commands, which is
        # the mode-loss alarm's business
        caps = (None,) if self.v_max is None else (None, self.v_max)
        # the neighbour's motion runs from its report, age_s ago; it brakes on hearing the
        # alarm, as we do: at its next control period, through its autopilot's lag
        delay = age_s + self.latency_s + lag
        longest, pad = 0.0, 0.0
        for cap in caps:
            mine = _Motion(own, own_v, own_age_s + lag, a, plan, own_age_s, cap)
            theirs = _Motion(peer, peer_v, delay, a, plan, age_s, cap)
            ends = (mine, theirs)
            # an end at rest may start off in any direction: a_max for its delay, then a stop
            pad = sum(a * e.delay**2 for e in ends if e.speed == 0.0)
            if mine.speed == 0.0 and theirs.speed == 0.0:
                # both at rest (a hovering swarm): every sample is today's length, and the
                # cap moves neither end, so the other cap gives the same; exact, not sampled
                longest = max(longest, math.dist(mine.at(0.0), theirs.at(0.0)))
                break
            longest = max(longest, _longest(mine, theirs))
        return longest + pad


def _longest(mine: _Motion, theirs: _Motion) -> float:
    """The longest the edge between two ends gets, sampled until both are at rest."""
    ends = (mine, theirs)
    t_end = max(e.t_rest - e.offset for e in ends)
    times = {0.0, t_end} | {t_end * k / _SAMPLES for k in range(1, _SAMPLES)}
    times |= {max(0.0, e.t_rest - e.offset) for e in ends}
    times |= {max(0.0, e.delay - e.offset) for e in ends}
    return max(math.dist(mine.at(t), theirs.at(t)) for t in times)


class _Motion:
    """One end of an edge: speeding up (to ``v_cap``) for ``delay`` seconds, then braking to rest.

    It accelerates and brakes along its velocity at ``a`` (on a common profile,
    at ``a`` scaled by its speed over the lead's, so every leg keeps its share,
    its cap is its share of ``v_cap``, and it goes no further than its share
    of what the lead has left). Times count from when ``p`` was reported,
    ``offset`` seconds ago.
    """

    __slots__ = (
        "decel",
        "delay",
        "offset",
        "p",
        "s_delay",
        "s_max",
        "s_ramp",
        "speed",
        "t_ramp",
        "t_rest",
        "u",
        "v_brake",
    )  # fmt: skip

    def __init__(
        self,
        p: Point,
        v: Velocity,
        delay: float,
        a: float,
        plan: tuple[float | None, float | None],
        offset: float,
        v_cap: float | None,
    ) -> None:
        profile_speed, left = plan
        self.p = p
        self.delay = delay
        self.offset = offset
        speed = math.hypot(*v)
        lead = max(speed, profile_speed or 0.0)
        # on a common profile every leg stops together: a slow leg brakes gently
        share = speed / lead if lead > 0 else 1.0
        self.decel = a * share
        if not self.decel > 0:
            speed = 0.0  # a crawl so slow its braking underflows: at rest (the pad covers it)
        self.speed = speed
        self.u = (v[0] / speed, v[1] / speed) if speed > 0 else (0.0, 0.0)
        cap = self.speed if v_cap is None else max(self.speed, v_cap * share)
        moving = self.speed > 0
        self.t_ramp = min(delay, (cap - self.speed) / self.decel) if moving else 0.0
        self.v_brake = self.speed + self.decel * self.t_ramp
        self.s_ramp = self.speed * self.t_ramp + self.decel * self.t_ramp**2 / 2
        self.s_delay = self.s_ramp + self.v_brake * (delay - self.t_ramp) if moving else 0.0
        self.t_rest = delay + (self.v_brake / self.decel if moving else 0.0)
        # on a plan an end stops at its destination at the latest: its share of the lead's rest
        self.s_max = math.inf if left is None else left * share + self.speed * offset

    def at(self, t: float) -> Point:
        """Where this end is ``t`` seconds from now."""
        t += self.offset
        if self.speed == 0.0:
            return self.p
        if t <= self.t_ramp:
            s = self.speed * t + self.decel * t * t / 2
        elif t <= self.delay:
            s = self.s_ramp + self.v_brake * (t - self.t_ramp)
        else:
            tb = min(t, self.t_rest) - self.delay
            s = self.s_delay + self.v_brake * tb - self.decel * tb * tb / 2
        s = min(s, self.s_max)
        return (self.p[0] + self.u[0] * s, self.p[1] + self.u[1] * s)

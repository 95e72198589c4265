"""The safety monitor alarms early enough to stop in time (issue 12), and never raises.

Two UAVs fly at up to ``v_max`` in any directions (apart, across, together)
from a state the monitor judged safe; each publishes its state every 0.2 s,
heard after up to the latency; the monitor runs at the control rate. When
either monitor alarms, that UAV brakes from the next control period on and the
other from when it hears the alarm, both at ``a_max`` along their velocities
(or, on a common profile, as the fastest leg's braking sets). Ground truth is
integrated finely; the edge never passes ``r_c``.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from agent.safety import SafetyMonitor

R_C = 70.0
GUARD_M = 1.0
PERIOD_S = 0.05
STATE_PERIOD_S = 0.2
LATENCY_S = 0.05
SUBSTEPS = 10


class Uav:
    """A point flying at constant velocity, then braking at ``decel`` to rest."""

    def __init__(self, p: tuple[float, float], v: tuple[float, float]) -> None:
        self.p = p
        self.v = v
        self.brake_at: float | None = None
        self.decel = 0.0

    def step(self, t: float, dt: float) -> None:
        if self.brake_at is not None and t >= self.brake_at:
            speed = math.hypot(*self.v)
            if speed > 0:
                new = max(0.0, speed - self.decel * dt)
                scale = new / speed
                mean = ((self.v[0] * (1 + scale) / 2), (self.v[1] * (1 + scale) / 2))
                self.p = (self.p[0] + mean[0] * dt, self.p[1] + mean[1] * dt)
                self.v = (self.v[0] * scale, self.v[1] * scale)
            return
        self.p = (self.p[0] + self.v[0] * dt, self.p[1] + self.v[1] * dt)

    def at_rest(self) -> bool:
        return self.v == (0.0, 0.0) or math.hypot(*self.v) < 1e-9


def fly(
    d0: float,
    bearing: float,
    va: tuple[float, float],
    vb: tuple[float, float],
    a_max: float,
    phase_s: tuple[float, float],
    latency_s: float,
    profile_speed: float | None,
    v_max: float,
) -> tuple[float, bool]:
    """Longest true edge length until both rest, and whether anything alarmed."""
    a = Uav((0.0, 0.0), va)
    b = Uav((d0 * math.cos(bearing), d0 * math.sin(bearing)), vb)
    uavs = {0: a, 1: b}
    for u in uavs.values():
        speed = math.hypot(*u.v)
        lead = max(speed, profile_speed or 0.0)
        u.decel = a_max * speed / lead if lead > 0 else a_max
    monitors = {
        i: SafetyMonitor(
            r_c=R_C,
            guard_m=GUARD_M,
            a_max=a_max,
            period_s=PERIOD_S,
            latency_s=LATENCY_S,
            v_max=v_max,
        )
        for i in uavs
    }
    # each UAV's last state, as published (position, time, velocity), and when it arrives
    published: dict[int, list[tuple[float, tuple[float, float], float, tuple[float, float]]]] = {
        i: [] for i in uavs
    }
    for i, u in uavs.items():  # the last two reports before t = 0: flying steadily since
        for t_rep in (-phase_s[i] - STATE_PERIOD_S, -phase_s[i]):
            p = (u.p[0] + u.v[0] * t_rep, u.p[1] + u.v[1] * t_rep)
            published[i].append((t_rep + latency_s, p, t_rep, u.v))
    next_pub = {i: STATE_PERIOD_S - phase_s[i] for i in uavs}
    dt = PERIOD_S / SUBSTEPS
    longest, alarmed, t, k = d0, False, 0.0, 0
    while True:
        if k % SUBSTEPS == 0:
            for i, u in uavs.items():
                j = 1 - i
                heard = [r for r in published[j] if r[0] <= t + 1e-12]
                _, p, t_rep, v = heard[-1]
                alarms = monitors[i].check(
                    u.p,
                    {j: (p, t_rep, v)},
                    t,
                    [j],
                    own_velocity=u.v,
                    profile_speed_m_s=profile_speed,
                )
                if alarms:
                    if t == 0.0:
                        return longest, True  # judged unsafe from the start: not our case
                    alarmed = True
                    for who, start in ((i, t + PERIOD_S), (j, t + latency_s + PERIOD_S)):
                        w = uavs[who]
                        w.brake_at = start if w.brake_at is None else min(w.brake_at, start)
        for i, u in uavs.items():
            if t >= next_pub[i] - 1e-12:
                published[i].append((t + latency_s, u.p, t, u.v))
                next_pub[i] += STATE_PERIOD_S
        for u in uavs.values():
            u.step(t, dt)
        t += dt
        k += 1
        longest = max(longest, math.dist(a.p, b.p))
        if all(u.at_rest() for u in uavs.values()) or (not alarmed and t > 60.0):
            return longest, alarmed


speed = st.floats(0.0, 1.0)
angle = st.floats(0.0, 2 * math.pi)


@pytest.mark.parametrize("common_profile", [False, True], ids=["own-a_max", "common-profile"])
@settings(max_examples=150, deadline=None)
@given(
    d0=st.floats(0.0, R_C - GUARD_M),
    bearing=angle,
    sa=speed,
    ha=angle,
    sb=speed,
    hb=angle,
    v_max=st.sampled_from([8.0, 20.0]),
    a_max=st.floats(1.0, 6.0),
    phase_a=st.floats(0.0, STATE_PERIOD_S),
    phase_b=st.floats(0.0, STATE_PERIOD_S),
    latency_s=st.floats(0.0, LATENCY_S),
    lead=st.floats(0.0, 1.0),
)
@example(  # together at 6 and 8 m/s: the trailing end speeding up hid the opening (70.31 m)
    d0=0.0,
    bearing=0.0,
    sa=0.75,
    ha=0.0,
    sb=1.0,
    hb=0.0,
    v_max=8.0,
    a_max=1.0,
    phase_a=0.0,
    phase_b=0.0,
    latency_s=0.0,
    lead=0.0,
)
def test_two_uavs_braking_when_alarmed_never_exceed_r_c(
    common_profile: bool,
    d0: float,
    bearing: float,
    sa: float,
    ha: float,
    sb: float,
    hb: float,
    v_max: float,
    a_max: float,
    phase_a: float,
    phase_b: float,
    latency_s: float,
    lead: float,
) -> None:
    va = (v_max * sa * math.cos(ha), v_max * sa * math.sin(ha))
    vb = (v_max * sb * math.cos(hb), v_max * sb * math.sin(hb))
    profile = None
    if common_profile:  # the fastest leg of the plan flies at least as fast as these two
        profile = max(math.hypot(*va), math.hypot(*vb)) + lead * v_max
    longest, alarmed = fly(
        d0, bearing, va, vb, a_max, (phase_a, phase_b), latency_s, profile, v_max
    )
    assume(longest <= R_C - GUARD_M or alarmed)  # started safe (else: judged so at t = 0)
    assert longest <= R_C, f"edge reached {longest:.2f} m (alarmed: {alarmed})"


FORMATION_PAD_M = 3.0
"""How far below the limit formation flight must stay to be sure of no alarm.

The neighbour's report is up to one state period old and it hears an alarm
one latency after us, so it may have been speeding up at ``a_max`` (a plan's
ramp) for 0.25 s longer than we have when both brake: up to 2.75 m more edge
at 4.4 m/s and 6 m/s² (checked over a grid of speeds, accelerations and ages;
at higher speeds the ``v_max`` cap leaves less room to speed up).
"""


@settings(max_examples=100, deadline=None)
@example(  # the worst corner: the neighbour 0.2 s stale, ahead, with room to speed up
    d0=R_C - GUARD_M - FORMATION_PAD_M, bearing=0.0, s=0.55, h=0.0, a_max=6.0,
    phase_a=0.0, phase_b=STATE_PERIOD_S,
)  # fmt: skip
@given(
    d0=st.floats(0.0, R_C - GUARD_M - FORMATION_PAD_M),
    bearing=angle,
    s=st.floats(0.05, 1.0),
    h=angle,
    a_max=st.floats(1.0, 6.0),
    phase_a=st.floats(0.0, STATE_PERIOD_S),
    phase_b=st.floats(0.0, STATE_PERIOD_S),
)
def test_flying_in_formation_raises_no_alarm(
    d0: float, bearing: float, s: float, h: float, a_max: float, phase_a: float, phase_b: float
) -> None:
    """Parallel flight at the same velocity keeps every edge: the prediction must not cry wolf.

    Below the limit by :data:`FORMATION_PAD_M` (the neighbour speeding up
    since its report and braking one latency later). Ends at rest get a pad
    instead: they may start off in any direction.
    """
    v = (8.0 * s * math.cos(h), 8.0 * s * math.sin(h))
    for t in (0.0, 0.1, 0.17):
        m = SafetyMonitor(
            r_c=R_C,
            guard_m=GUARD_M,
            a_max=a_max,
            period_s=PERIOD_S,
            latency_s=LATENCY_S,
            v_max=8.0,
        )
        age = phase_b
        peer = (d0 * math.cos(bearing) - v[0] * age, d0 * math.sin(bearing) - v[1] * age)
        assert m.check((0.0, 0.0), {1: (peer, t - age, v)}, t, [1], own_velocity=v) == []


reports = st.one_of(
    st.tuples(st.tuples(st.floats(), st.floats()), st.floats()),
    st.tuples(
        st.tuples(st.floats(), st.floats()), st.floats(), st.tuples(st.floats(), st.floats())
    ),
)


@settings(max_examples=300, deadline=None)
@given(
    own=st.tuples(st.floats(), st.floats()),
    own_v=st.tuples(st.floats(), st.floats()),
    rep=reports,
    now=st.floats(),
    a_max=st.one_of(st.none(), st.floats(0.1, 10.0)),
    profile=st.one_of(st.none(), st.floats()),
)
# found by this test: a crawl of 2.7e-236 m/s beside a huge profile speed, whose braking underflowed
@example(own=(0.0, 0.0), own_v=(0.0, 2.7e-236), rep=((0.0, 0.0), 0.0), now=0.0, a_max=0.125,
         profile=1.2e87)  # fmt: skip
def test_the_monitor_never_raises(
    own: tuple[float, float],
    own_v: tuple[float, float],
    rep: tuple,  # type: ignore[type-arg]
    now: float,
    a_max: float | None,
    profile: float | None,
) -> None:
    """Any numbers at all, NaN, infinities and 1.7e308 included: an answer, never an exception."""
    m = SafetyMonitor(r_c=R_C, guard_m=GUARD_M, a_max=a_max)
    out = m.check(own, {1: rep}, now, [1, 2], own_velocity=own_v, profile_speed_m_s=profile)
    for peer, length in out:
        assert peer == 1 and math.isfinite(length)
    if out == [] and m.ignored:
        assert m.ignored == {1: 1}


def test_a_report_at_1_7e308_is_ignored_and_counted() -> None:
    """Issue 12: a UAV state at (1.7e308, 1.7e308) made its neighbour exit (Alarm(length=inf))."""
    m = SafetyMonitor(r_c=R_C, guard_m=GUARD_M, a_max=1.5)
    reports = {4: ((1.7e308, 1.7e308), 10.0, (0.0, 0.0)), 2: ((0.0, 69.5), 10.0)}
    assert m.check((-1.7e308, 0.0), reports, 10.0, [4]) == []
    assert m.check((0.0, 0.0), reports, 10.0, [4, 2]) == [(2, 69.5)]
    assert m.ignored == {4: 2}
    nan = {3: ((math.nan, 0.0), 10.0)}
    assert m.check((0.0, 0.0), nan, 10.0, [3]) == [] and m.ignored[3] == 1


def test_no_own_velocity_yet_still_judges_the_length() -> None:
    """Before the autopilot reports a velocity (NaN), edges are judged at rest, not skipped."""
    m = SafetyMonitor(r_c=R_C, guard_m=GUARD_M, a_max=1.5)
    reports = {2: ((69.5, 0.0), 10.0, (0.0, 0.0))}
    assert m.check((0.0, 0.0), reports, 10.0, [2], own_velocity=(math.nan, 0.0)) == [(2, 69.5)]
    assert m.check((math.nan, 0.0), reports, 12.0, [2]) == [] and not m.ignored

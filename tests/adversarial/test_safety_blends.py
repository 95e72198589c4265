"""The safety monitor on a blend a UAV leaves (issue 15): it alarms before the edge is lost.

Five UAVs fly a sound blend of :mod:`planner.blend` (a 65 m chain veering or
rotating mid-flight, r_c 70 m), publishing their state every 0.2 s, heard one
latency later, every UAV checking its edges at the control rate with its own
leg and its neighbours' legs, as the node passes them. From some instant in
the blend's window the chain's last UAV leaves its path: it accelerates at
``a_dev`` in a fixed direction on top of its setpoints (wind, a failing
autopilot). On the first alarm on its edge both ends hold as the agents do:
the alarming end from its next control period, the other when it hears the
alarm; each halts its leg along the blended path (``Leg.braked``) and the
leaver's own drift brakes at ``a_max``. Ground truth is sampled every 10 ms:
the edge never passes ``r_c``.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.protocol import Leg
from agent.safety import SafetyMonitor
from planner import Point
from planner.blend import Blend, course, transition

R_C = 70.0
GUARD_M = 1.0
PERIOD_S = 0.05
STATE_PERIOD_S = 0.2
LATENCY_S = 0.05
V_MAX, A_MAX = 12.0, 2.0
EDGE = (3, 4)
"""The watched edge; UAV 4, the chain's end, leaves its plan."""


def chain(spacing_m: float, heading: float, origin: Point = (0.0, 0.0)) -> dict[int, Point]:
    """Five UAVs in a line, ``spacing_m`` apart, along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    return {k: (origin[0] + k * spacing_m * c, origin[1] + k * spacing_m * s) for k in range(5)}


SWITCHES = {
    "veer": (chain(65.0, 0.0), chain(65.0, 0.0, (500.0, 0.0)), chain(65.0, 0.3, (420.0, 120.0))),
    "rotate": (chain(65.0, 0.0), chain(65.0, 0.0, (600.0, 0.0)), chain(65.0, 1.5, (450.0, -150.0))),
}
T0 = 12.0


def blended_legs(name: str) -> tuple[dict[int, Leg], Blend]:
    """The legs the agents fly for the switch ``name`` at ``T0`` (as ``Committed.leg`` builds)."""
    start, dest, new = SWITCHES[name]
    old = course(start, dest, t_dep=0.0, v_max=V_MAX, a_max=A_MAX)
    tr = transition(old, new, T0, v_max=V_MAX, a_max=A_MAX)
    assert tr is not None and isinstance(tr.motion, Blend)
    b = tr.motion
    top = b.new
    return {u: Leg(top.start[u], top.dest[u], top.profile, None, b.only([u])) for u in b.ids}, b


class Drift:
    """The leaver's offset from its setpoints: ``a_dev`` along ``u`` from ``t_off``, then a stop."""

    def __init__(self, t_off: float, a_dev: float, heading: float) -> None:
        self.t_off, self.a_dev = t_off, a_dev
        self.u = (math.cos(heading), math.sin(heading))
        self.t_brake = math.inf

    def at(self, t: float) -> tuple[Point, Point]:
        """Offset and its rate at ``t``."""
        if t <= self.t_off:
            return (0.0, 0.0), (0.0, 0.0)
        t1 = min(t, self.t_brake) - self.t_off
        s, v = self.a_dev * t1 * t1 / 2, self.a_dev * t1
        if t > self.t_brake:
            tb = min(t - self.t_brake, v / A_MAX)
            s, v = s + v * tb - A_MAX * tb * tb / 2, v - A_MAX * tb
        return (s * self.u[0], s * self.u[1]), (v * self.u[0], v * self.u[1])


def fly_off(name: str, t_off: float, a_dev: float, heading: float, phase_s: float) -> dict:
    """Fly the switch with UAV 4 leaving its path; what happened on edge (3, 4)."""
    legs, b = blended_legs(name)
    flown = dict(legs)
    drift = Drift(t_off, a_dev, heading)

    def truth(u: int, t: float) -> tuple[Point, Point]:
        p, v = flown[u].setpoint(t)
        if u != 4:
            return p, v
        (dx, dy), (dvx, dvy) = drift.at(t)
        return (p[0] + dx, p[1] + dy), (v[0] + dvx, v[1] + dvy)

    monitors = {
        u: SafetyMonitor(
            r_c=R_C, guard_m=GUARD_M, a_max=A_MAX, period_s=PERIOD_S, latency_s=LATENCY_S,
            v_max=V_MAX,
        )
        for u in EDGE
    }  # fmt: skip
    first: float | None = None
    t_end = b.t_end + 2.0
    k = int((t_off - 1.0) / PERIOD_S)
    while k * PERIOD_S < t_end:
        now = k * PERIOD_S
        k += 1
        t_rep = math.floor((now - LATENCY_S - phase_s) / STATE_PERIOD_S) * STATE_PERIOD_S
        t_rep += phase_s
        for u in EDGE:
            n = EDGE[1] if u == EDGE[0] else EDGE[0]
            own, own_v = truth(u, now)
            p, v = truth(n, t_rep)
            got = monitors[u].check(
                own,
                {n: (p, t_rep, v)},
                now,
                [n],
                own_velocity=own_v,
                own_plan=flown[u],
                plans={n: legs[n]},
            )
            if got and first is None:
                first = now
                brake = {u: now + PERIOD_S, n: now + LATENCY_S + PERIOD_S}
                for w, t_b in brake.items():
                    flown[w] = legs[w].braked(t_b)
                drift.t_brake = brake[4]
                t_end = max(flown[3].t_end, flown[4].t_end, brake[4] + V_MAX / A_MAX) + 1.0
    longest, t_long = 0.0, None
    t = t_off - 1.0
    while t < t_end:
        d = math.dist(truth(3, t)[0], truth(4, t)[0])
        longest = max(longest, d)
        if t_long is None and d > R_C - GUARD_M:
            t_long = t
        t += 0.01
    return {"first": first, "longest": longest, "t_long": t_long, "window": b.duration_s}


@pytest.mark.parametrize("name", list(SWITCHES))
def test_a_uav_leaving_its_blend_away_from_its_neighbour_alarms_in_time(name: str) -> None:
    _, b = blended_legs(name)
    got = fly_off(name, b.t0 + b.duration_s / 3, A_MAX, 0.0, 0.1)  # east: away from UAV 3
    print(f"{name}: {got}")
    assert got["first"] is not None, "a UAV leaving its plan went unnoticed"
    assert got["longest"] <= R_C, got


@settings(max_examples=8, deadline=None)
@given(
    name=st.sampled_from(list(SWITCHES)),
    when=st.floats(0.0, 1.0),
    a_dev=st.floats(0.5, 1.25 * A_MAX),
    heading=st.floats(0.0, 2 * math.pi),
    phase_s=st.floats(0.0, STATE_PERIOD_S),
)
def test_a_uav_leaving_its_blend_never_breaks_the_edge(
    name: str, when: float, a_dev: float, heading: float, phase_s: float
) -> None:
    _, b = blended_legs(name)
    got = fly_off(name, b.t0 + when * b.duration_s, a_dev, heading, phase_s)
    assert got["longest"] <= R_C, got
    if got["t_long"] is not None:  # it passed the guard band: an alarm came first
        assert got["first"] is not None and got["first"] < got["t_long"], got

"""The safety monitor does not hold a sound plan (issue 12 follow-up).

The e2e swarm (``tests/agent/test_swarm_e2e.py``: ``r_c`` 70 m, ``v_max``
8 m/s) flies ULMC plans whose edges end around 65 m, on a common profile.
Here five UAVs fly such plans exactly as ULMC does (straight legs, a common
start and arrival, the longest leg on a trapezoid at ``a_max`` up to
``v_max``, every other leg its share of it), publish their state every 0.2 s,
heard one latency later, and every UAV checks every edge at the control rate
with the profile the node passes: no check may alarm.
"""

from __future__ import annotations

import math

import pytest

from agent.safety import SafetyMonitor
from planner import Point

R_C = 70.0
GUARD_M = 1.0
V_MAX = 8.0
PERIOD_S = 0.05
STATE_PERIOD_S = 0.2
LATENCY_S = 0.05
EDGES = ((0, 1), (1, 2), (2, 3), (3, 4))
"""A chain: every UAV but the ends watches two edges."""


def chain(spacing_m: float, heading: float, origin: Point = (0.0, 0.0)) -> list[Point]:
    """Five UAVs in a line, ``spacing_m`` apart, along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    return [(origin[0] + k * spacing_m * c, origin[1] + k * spacing_m * s) for k in range(5)]


PLANS = {
    # the whole formation at 65 m moves 200 m east, every leg alike at 8 m/s
    "translate": (chain(65.0, 0.0), chain(65.0, 0.0, (200.0, 0.0))),
    # the edges open from 40 to 65 m along the flight: co-directional legs of
    # different speeds, the case where the trailing end speeding up hid the opening
    "open along": (chain(40.0, 0.0), chain(65.0, 0.0, (200.0, 0.0))),
    # the edges close from 65 to 40 m along the flight
    "close along": (chain(65.0, 0.0), chain(40.0, 0.0, (200.0, 0.0))),
    # UAV 0 keeps its spot (its own leg is still) while the others open out from it
    "one stays": (chain(40.0, 0.0), chain(65.0, 0.0)),
    # a line east turns into a line north, 65 m edges at both ends (shorter between)
    "turn": (chain(65.0, 0.0), chain(65.0, math.pi / 2, (150.0, -100.0))),
    # opens sideways: 40 m east-west to 65 m, while moving north
    "open across": (chain(40.0, 0.0), chain(65.0, 0.0, (-50.0, 250.0))),
}


def profile(length_m: float, a_max: float) -> tuple[float, float]:
    """The lead's trapezoid: its cruise speed and the total flight time."""
    v = min(V_MAX, math.sqrt(length_m * a_max))
    return v, length_m / v + v / a_max


def lead_at(t: float, length_m: float, a_max: float) -> tuple[float, float]:
    """The lead's distance flown and speed ``t`` seconds after the start."""
    v, total = profile(length_m, a_max)
    t = min(max(t, 0.0), total)
    t_acc = v / a_max
    if t <= t_acc:
        return a_max * t * t / 2, a_max * t
    if t <= total - t_acc:
        return v * t_acc / 2 + v * (t - t_acc), v
    left = total - t
    return length_m - a_max * left * left / 2, a_max * left


def fly_plan(
    start: list[Point], end: list[Point], a_max: float, phase_s: float
) -> tuple[list[tuple[float, int, int, float]], float]:
    """Alarms raised while flying the plan (time, by, on, length), and the longest prediction."""
    legs = [math.dist(p, q) for p, q in zip(start, end, strict=True)]
    lead = max(legs)
    _, total = profile(lead, a_max)

    def state(u: int, t: float) -> tuple[Point, tuple[float, float]]:
        s, v = lead_at(t, lead, a_max)
        f = s / lead
        p, q = start[u], end[u]
        share = legs[u] / lead
        ux, uy = ((q[0] - p[0]) / legs[u], (q[1] - p[1]) / legs[u]) if legs[u] else (0.0, 0.0)
        return (p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])), (
            v * share * ux,
            v * share * uy,
        )

    monitors = {
        u: SafetyMonitor(
            r_c=R_C,
            guard_m=GUARD_M,
            a_max=a_max,
            period_s=PERIOD_S,
            latency_s=LATENCY_S,
            v_max=V_MAX,
        )
        for u in range(5)
    }
    alarms: list[tuple[float, int, int, float]] = []
    longest = 0.0
    steps = int((total + 2.0) / PERIOD_S) + 1
    for k in range(steps):
        now = k * PERIOD_S
        s_lead, v_lead = lead_at(now, lead, a_max)
        # the newest report heard: published on the state period (phase-shifted), one latency ago
        t_rep = math.floor((now - LATENCY_S - phase_s) / STATE_PERIOD_S) * STATE_PERIOD_S
        t_rep += phase_s
        for u in range(5):
            own, own_v = state(u, now)
            nbrs = [b if a == u else a for a, b in EDGES if u in (a, b)]
            reports = {}
            for n in nbrs:
                p, v = state(n, t_rep)
                reports[n] = (p, t_rep, v)
                longest = max(
                    longest,
                    monitors[u].predict(
                        own,
                        own_v,
                        p,
                        v,
                        age_s=now - t_rep,
                        profile_speed_m_s=v_lead,
                        profile_left_m=lead - s_lead,
                    ),
                )
            got = monitors[u].check(
                own,
                reports,
                now,
                nbrs,
                own_velocity=own_v,
                profile_speed_m_s=v_lead,
                profile_left_m=lead - s_lead,
            )
            alarms += [(now, u, n, length) for n, length in got]
    return alarms, longest


@pytest.mark.parametrize("a_max", [1.5, 2.0])
@pytest.mark.parametrize("phase_s", [0.0, 0.15])
@pytest.mark.parametrize("name", list(PLANS))
def test_a_sound_plan_with_edges_near_65_m_raises_no_alarm(
    name: str, a_max: float, phase_s: float
) -> None:
    start, end = PLANS[name]
    for a, b in EDGES:  # the plan is sound, with edges of up to 65 m at either end
        assert math.dist(start[a], start[b]) <= 65.0 + 1e-9
        assert math.dist(end[a], end[b]) <= 65.0 + 1e-9
    alarms, longest = fly_plan(start, end, a_max, phase_s)
    print(f"{name}, a_max {a_max}: longest prediction {longest:.2f} m (limit {R_C - GUARD_M})")
    assert alarms == [], f"a sound plan alarmed: {alarms[:3]} (longest prediction {longest:.2f} m)"

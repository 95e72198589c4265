"""The safety monitor's shortcut for a hovering edge is exact (issue 16, cheap agents).

With both ends at rest, every sample of the braking prediction is today's
length, so :meth:`agent.safety.SafetyMonitor.predict` takes it without
sampling. On random cases (positions, report ages, profiles, caps) it gives
the same number, to the last bit, as the sampled prediction, and so the same
verdict; and it does skip the sampling (which it did not before).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent import safety
from agent.safety import SafetyMonitor, _longest, _Motion


def _sampled(
    m: SafetyMonitor,
    own: tuple[float, float],
    own_v: tuple[float, float],
    peer: tuple[float, float],
    peer_v: tuple[float, float],
    age_s: float,
    own_age_s: float,
    plan: tuple[float | None, float | None],
) -> float:
    """The prediction as the monitor made it before the shortcut: every cap, sampled."""
    assert m.a_max is not None
    speed, left = plan
    if not speed or left is None or not left >= 0:
        left = None
    lag = m.lag_s + 2 * m.period_s
    caps = (None,) if m.v_max is None else (None, m.v_max)
    longest, pad = 0.0, 0.0
    for cap in caps:
        mine = _Motion(own, own_v, own_age_s + lag, m.a_max, (speed, left), own_age_s, cap)
        theirs = _Motion(
            peer, peer_v, age_s + m.latency_s + lag, m.a_max, (speed, left), age_s, cap
        )
        longest = max(longest, _longest(mine, theirs))
        pad = sum(m.a_max * e.delay**2 for e in (mine, theirs) if e.speed == 0.0)
    return longest + pad


@pytest.mark.parametrize("v_max", [None, 12.0])
def test_at_rest_the_prediction_equals_the_sampled_one_on_random_cases(
    v_max: float | None,
) -> None:
    rng = np.random.default_rng(16)
    m = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=2.0, v_max=v_max)
    for _ in range(500):
        own = (float(rng.uniform(-500, 500)), float(rng.uniform(-500, 500)))
        peer = (own[0] + float(rng.normal(0, 40)), own[1] + float(rng.normal(0, 40)))
        age, own_age = float(rng.uniform(0, 1)), float(rng.uniform(0, 0.3))
        plan = (
            (None, None)
            if rng.random() < 0.5
            else (float(rng.uniform(0, 12)), float(rng.uniform(0, 300)))
        )
        at_rest = (0.0, 0.0)
        got = m.predict(
            own,
            at_rest,
            peer,
            at_rest,
            age_s=age,
            profile_speed_m_s=plan[0],
            profile_left_m=plan[1],
            own_age_s=own_age,
        )
        assert got == _sampled(m, own, at_rest, peer, at_rest, age, own_age, plan)
        # and the verdict is the same as the sampled one, either side of the limit
        assert (got > m.limit) == (
            _sampled(m, own, at_rest, peer, at_rest, age, own_age, plan) > m.limit
        )


def test_moving_ends_are_still_sampled_and_unchanged() -> None:
    rng = np.random.default_rng(7)
    m = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=2.0, v_max=12.0)
    for _ in range(300):
        own = (float(rng.uniform(-100, 100)), float(rng.uniform(-100, 100)))
        peer = (own[0] + float(rng.normal(0, 40)), own[1] + float(rng.normal(0, 40)))
        # one end moving (or both), the other perhaps at rest
        v1 = (float(rng.normal(0, 5)), float(rng.normal(0, 5)))
        v2 = (0.0, 0.0) if rng.random() < 0.3 else (float(rng.normal(0, 5)), 0.0)
        age = float(rng.uniform(0, 1))
        got = m.predict(own, v1, peer, v2, age_s=age)
        assert got == _sampled(m, own, v1, peer, v2, age, 0.0, (None, None))


def test_a_hovering_edge_is_not_sampled(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = safety._longest

    def counting(mine: _Motion, theirs: _Motion) -> float:
        calls.append(1)
        return real(mine, theirs)

    monkeypatch.setattr(safety, "_longest", counting)
    m = SafetyMonitor(r_c=70.0, guard_m=1.0, a_max=2.0, v_max=12.0)
    rest = (0.0, 0.0)
    near = m.check((0.0, 0.0), {1: ((60.0, 0.0), 10.0, rest)}, 10.05, [1], own_t=10.02)
    assert near == [] and calls == []
    # at rest, 68.5 m: today's length plus the pads passes r_c - guard_m = 69 m
    far = m.check((0.0, 0.0), {2: ((68.5, 0.0), 10.0, rest)}, 10.05, [2], own_t=10.02)
    assert far == [(2, 68.5)] and calls == []
    assert math.isclose(
        m.predict((0.0, 0.0), rest, (68.5, 0.0), rest, age_s=0.05),
        68.5
        + 2.0
        * ((m.lag_s + 2 * m.period_s) ** 2 + (0.05 + m.latency_s + m.lag_s + 2 * m.period_s) ** 2),
    )
    m.check((0.0, 0.0), {3: ((60.0, 0.0), 10.0, (1.0, 0.0))}, 10.05, [3])  # moving: sampled
    assert calls

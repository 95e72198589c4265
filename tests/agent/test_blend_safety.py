"""The safety monitor on blended motions (issue 15): sound blends never alarm, unsound ones do.

As in ``tests/adversarial/test_safety_plans.py``: every UAV publishes its
state every 0.2 s, heard one latency later, and checks its edges at the
control rate with what the node passes (``Leg.lead``). The motions are
blends of :mod:`planner.blend` flown by the agent's :class:`~agent.protocol.Leg`,
first on chains whose edges sit at 65 m (r_c 70 m, margin 5 m), then the
demo's own scenario (10 UAVs, 20 targets, seed 1) through the protocol.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from agent.config import SwarmConfig, load
from agent.messages import Decision
from agent.node import watched_plans
from agent.protocol import Leg
from agent.safety import SafetyMonitor
from experiments.scenario import Scenario, generate
from experiments.swarmfiles import write_swarm_files
from planner import Point
from planner.blend import Blend, Course, course, transition

from .harness import Harness

R_C = 70.0
GUARD_M = 1.0
PERIOD_S = 0.05
STATE_PERIOD_S = 0.2
LATENCY_S = 0.05
EDGES = ((0, 1), (1, 2), (2, 3), (3, 4))


def chain(spacing_m: float, heading: float, origin: Point = (0.0, 0.0)) -> dict[int, Point]:
    """Five UAVs in a line, ``spacing_m`` apart, along ``heading``."""
    c, s = math.cos(heading), math.sin(heading)
    return {k: (origin[0] + k * spacing_m * c, origin[1] + k * spacing_m * s) for k in range(5)}


def legs_of(motion: Blend | Course) -> dict[int, Leg]:
    """The legs the agents fly for ``motion`` (as ``Committed.leg`` builds them)."""
    top = motion.new if isinstance(motion, Blend) else motion
    mine = {u: motion.only([u]) if isinstance(motion, Blend) else None for u in motion.ids}
    return {u: Leg(top.start[u], top.dest[u], top.profile, None, mine[u]) for u in motion.ids}


def fly(
    legs: dict[int, Leg], t_from: float, t_to: float, a_max: float, v_max: float, phase_s: float
) -> tuple[list[tuple[float, int, int, float]], float]:
    """Alarms (time, by, on, length) while the legs are flown, and the longest true edge."""
    monitors = {
        u: SafetyMonitor(
            r_c=R_C,
            guard_m=GUARD_M,
            a_max=a_max,
            period_s=PERIOD_S,
            latency_s=LATENCY_S,
            v_max=v_max,
        )
        for u in legs
    }
    alarms: list[tuple[float, int, int, float]] = []
    longest = 0.0
    steps = int((t_to - t_from) / PERIOD_S) + 1
    for k in range(steps):
        now = t_from + k * PERIOD_S
        t_rep = math.floor((now - LATENCY_S - phase_s) / STATE_PERIOD_S) * STATE_PERIOD_S
        t_rep += phase_s
        for u, leg in legs.items():
            own, own_v = leg.setpoint(now)
            nbrs = [b if a == u else a for a, b in EDGES if u in (a, b)]
            reports = {}
            for n in nbrs:
                p, v = legs[n].setpoint(t_rep)
                reports[n] = (p, t_rep, v)
                longest = max(longest, math.dist(own, legs[n].setpoint(now)[0]))
            lead, left = leg.lead(now) or (None, None)
            got = monitors[u].check(
                own,
                reports,
                now,
                nbrs,
                own_velocity=own_v,
                profile_speed_m_s=lead,
                profile_left_m=left,
                own_plan=leg,
                plans={n: legs[n] for n in nbrs},
            )
            alarms += [(now, u, n, length) for n, length in got]
    return alarms, longest


SWITCHES = {
    # cruising east in a line at 65 m, the target moves north-east: turn while moving
    "veer": (chain(65.0, 0.0), chain(65.0, 0.0, (500.0, 0.0)), chain(65.0, 0.3, (420.0, 120.0))),
    # a line east turns into a line north, 65 m edges at both ends
    "rotate": (chain(65.0, 0.0), chain(65.0, 0.0, (600.0, 0.0)), chain(65.0, 1.5, (450.0, -150.0))),
    # the edges open from 40 to 65 m while the destination shifts sideways
    "open": (chain(40.0, 0.0), chain(65.0, 0.0, (500.0, 0.0)), chain(65.0, 0.0, (450.0, 80.0))),
    # shorten the flight: the new destinations lie behind the old ones, ahead of the swarm
    "shorten": (chain(65.0, 0.0), chain(65.0, 0.0, (600.0, 0.0)), chain(65.0, 0.0, (300.0, 30.0))),
}


@pytest.mark.parametrize("phase_s", [0.0, 0.15])
@pytest.mark.parametrize("name", list(SWITCHES))
def test_a_sound_blend_raises_no_alarm(name: str, phase_s: float) -> None:
    start, dest, new = SWITCHES[name]
    v_max, a_max = 12.0, 2.0
    old = course(start, dest, t_dep=0.0, v_max=v_max, a_max=a_max)
    t0 = 12.0  # cruising
    tr = transition(old, new, t0, v_max=v_max, a_max=a_max)
    assert tr is not None and not tr.braked and isinstance(tr.motion, Blend), name
    legs = legs_of(tr.motion)
    alarms, longest = fly(legs, t0 - 2.0, tr.t_end + 2.0, a_max, v_max, phase_s)
    print(f"{name}: window {tr.motion.duration_s:.2f} s, longest edge {longest:.2f} m")
    assert longest <= R_C - 5.0 + 1e-6
    assert alarms == [], f"a sound blend alarmed: {alarms[:3]}"


def test_an_unsound_blend_alarms_before_the_edge_is_long() -> None:
    """A 'blend' into destinations that stretch an edge to 80 m: the monitor sees it coming."""
    v_max, a_max = 12.0, 2.0
    start, dest = chain(65.0, 0.0), chain(65.0, 0.0, (500.0, 0.0))
    old = course(start, dest, t_dep=0.0, v_max=v_max, a_max=a_max)
    t0 = 12.0
    here = old.positions(t0)
    bad = dict(chain(65.0, 0.0, (450.0, 0.0)))
    bad[4] = (bad[3][0] + 80.0, bad[3][1])  # edge (3, 4) ends at 80 m
    new = course(here, bad, t_dep=t0, v_max=v_max, a_max=a_max)
    motion = Blend(old, new, t0, 4.0)
    legs = legs_of(motion)
    alarms, _ = fly(legs, t0 - 2.0, motion.t_end + 2.0, a_max, v_max, 0.0)
    assert alarms, "an unsound blend went unnoticed"
    first = alarms[0][0]
    t_long = next(
        t0 + k * 0.01
        for k in range(100_000)
        if math.dist(legs[3].setpoint(t0 + k * 0.01)[0], legs[4].setpoint(t0 + k * 0.01)[0])
        > R_C - GUARD_M
    )
    assert first < t_long, f"alarmed at {first:.2f} s, after the edge passed the guard"


class Watch:
    """Every agent's safety monitor as the node calls it, while the harness flies.

    Positions as in the demo test (each state heard one latency after its
    0.2 s tick); halts from the states (``State.halt_t``). Records the alarms
    (time, by, on, length, why), the longest edge between setpoints, and the
    fastest a setpoint moved between two steps (a decision that makes a
    UAV's setpoint jump shows as a speed far over ``v_max``).
    """

    def __init__(self, h: Harness, cfg: SwarmConfig) -> None:
        self.monitors = {
            u: SafetyMonitor(
                r_c=cfg.r_c, guard_m=cfg.guard_m, a_max=cfg.a_max, period_s=PERIOD_S,
                latency_s=LATENCY_S, v_max=cfg.v_max,
            )
            for u in h.protos
        }  # fmt: skip
        self.alarms: list[tuple[float, int, int, float, str]] = []
        self.longest = 0.0
        self.fastest = (0.0, -1, 0.0)
        """(speed, UAV, time): the fastest step of any setpoint."""
        self._last: dict[int, tuple[float, Point]] = {}

    def __call__(self, hh: Harness) -> None:
        now = hh.now
        t_rep = math.floor((now - LATENCY_S) / STATE_PERIOD_S) * STATE_PERIOD_S
        for u, p in hh.protos.items():
            if u in hh.silent:
                continue
            own, own_v = hh.legs[u].setpoint(now)
            last = self._last.get(u)
            if last is not None and now > last[0]:
                speed = math.dist(own, last[1]) / (now - last[0])
                self.fastest = max(self.fastest, (speed, u, now))
            self._last[u] = (now, own)
            nbrs = list(p.guarded_neighbors(now))
            reports = {}
            for n in nbrs:
                q, v = hh.legs[n].setpoint(t_rep)
                reports[n] = (q, t_rep, v)
                self.longest = max(self.longest, math.dist(own, hh.legs[n].setpoint(now)[0]))
            leg = p.snapshot().leg
            lead, left = leg.lead(now) or (None, None)
            m = self.monitors[u]
            got = m.check(
                own, reports, now, nbrs, own_velocity=own_v, profile_speed_m_s=lead,
                profile_left_m=left, own_plan=leg, plans=watched_plans(p, nbrs, now),
            )  # fmt: skip
            self.alarms.extend((now, u, n, length, m.why.get(n, "")) for n, length in got)


def watched(
    k: int, m: int, seed: int, tmp_path: Path, *, blend: bool
) -> tuple[Scenario, SwarmConfig, Harness, Watch]:
    """The demo's kind of scenario (``k`` UAVs, ``m`` targets) on ideal airframes, watched."""
    sc = generate(k, m, seed, size_m=500.0, mean_interval_s=3.0)
    files = write_swarm_files(sc, tmp_path, v_max=12.0, a_max=2.0, area_half_m=500.0)
    cfg = dataclasses.replace(load(files.swarm), blend=blend)
    h = Harness(cfg, seed=1, dt=PERIOD_S, fly=True)
    w = Watch(h, cfg)
    h.check = w
    return sc, cfg, h, w


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("blend", [True, False], ids=["blending", "braking"])
def test_the_demos_plans_raise_no_alarm_and_never_jump(tmp_path: Path, blend: bool) -> None:
    """The demo's scenario through the protocol on ideal airframes, every edge watched, and
    no setpoint faster than ``v_max``: a plan that departs after the running one ends is
    decided while it still flies, which flies on (it jumped to its end: 4.3 m/s to rest
    in one step, and the monitors then judged the edge off the plan, a 69.8 m alarm)."""
    sc, cfg, h, w = watched(10, 20, 1, tmp_path, blend=blend)
    t_start = h.now
    ids: list[int] = []
    for spec in sorted(sc.targets, key=lambda t: (t.t, t.id)):
        while h.now < t_start + spec.t:
            h.step()
        reply = h.submit(spec.x, spec.y, spec.id)
        assert reply.accepted, reply
        ids.append(spec.id)

    def done() -> bool:
        final = dict(h.snap(h.coordinator).final)
        return all(i in final for i in ids)

    h.run_until(done, timeout_s=400.0)
    blended = [d for d in h.decisions if isinstance(d, Decision) and d.blend_s > 0]
    braked = h.snap(h.coordinator).braked_transitions
    final = dict(h.snap(h.coordinator).final)
    covered = sum(1 for i in ids if final.get(i) == "covered")
    print(
        f"demo scenario on ideal airframes: {covered}/{len(ids)} covered in "
        f"{h.now - t_start:.1f} s, {len(blended)} blended and {braked} braked transitions, "
        f"longest edge {w.longest:.2f} m, alarms {len(w.alarms)}, fastest setpoint "
        f"{w.fastest[0]:.2f} m/s (UAV {w.fastest[1]} at {w.fastest[2] - t_start:.2f} s)"
    )
    assert bool(blended) == blend, "the demo's scenario folds targets in mid-flight"
    assert w.alarms == [], f"a sound plan alarmed: {w.alarms[:3]}"
    assert w.longest <= cfg.r_c - cfg.margin_m + 1e-6
    assert w.fastest[0] <= cfg.v_max * 1.001, f"a setpoint jumped: {w.fastest}"
    assert covered == len(ids)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_uav_killed_in_a_blend_halts_everyone_without_an_alarm(tmp_path: Path) -> None:
    """The killed-agent demo (6 UAVs, seed 3, UAV 2 killed 8 s in, inside a blend's window)
    on ideal airframes: everyone halts along the blend and no monitor alarms (6 alarms
    before ``State.halt_t``: each monitor guessed its halting neighbours' halts)."""
    sc, cfg, h, w = watched(6, 6, 3, tmp_path, blend=True)
    t_start = h.now
    ids: list[int] = []
    in_blend = False
    for spec in sorted(sc.targets, key=lambda t: (t.t, t.id)):
        while h.now < t_start + spec.t:
            if not h.silent and h.now >= t_start + 8.0:
                c = h.snap(0)
                in_blend = c.blend is not None and c.blend.t0 <= h.now < c.blend_end
                h.kill(2)
            h.step()
        assert h.submit(spec.x, spec.y, spec.id).accepted
        ids.append(spec.id)
    h.run_until(lambda: set(ids) <= dict(h.snap(h.coordinator).final).keys(), timeout_s=300.0)
    assert in_blend, "the kill lands inside a blend's window"
    assert w.alarms == [], f"alarms: {w.alarms[:3]}"
    assert w.longest <= cfg.r_c - cfg.margin_m + 1e-6
    assert w.fastest[0] <= cfg.v_max * 1.001, f"a setpoint jumped: {w.fastest}"
    final = dict(h.snap(h.coordinator).final)
    assert all(final[i] == "covered" for i in ids)

"""Issue 15, agent side: a midway plan blends into the running one instead of braking to rest.

Scripted through the in-memory harness: the decision carries the blend
(``Decision.blend_s``, ``blend_from``), every UAV flies the same blended
motion with continuous velocity and every Ẽ edge within ``r_c - margin``; a
hold inside the window halts every UAV along the blended path; forged blends
are refused; braking stays where no blend fits, and is counted.
"""

from __future__ import annotations

import dataclasses
import math
import re

import msgspec
import numpy as np
import pytest

from agent.errors import RemoteProtocolError
from agent.messages import Bounds, Decision, Stage, TargetStatus, decode, encode
from agent.protocol import Leg, SwarmProtocol
from agent.protocol.checks import problem
from agent.protocol.decisions import blend_of
from agent.protocol.records import Committed, xy
from planner import Topology
from planner.blend import A_HEADROOM, HALT_CAP, Blend, Course, Halt, brake

from .harness import Harness, swarm_config

V_MAX = 12.0
A_MAX = 2.0
MARGIN_M = 5.0


def line(k: int = 5, gap: float = 60.0) -> Harness:
    """A chain of ``k`` UAVs ``gap`` apart flying the demo's speed and acceleration."""
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (gap * i, 0.0) for i in range(k)}
    cfg = swarm_config(topo, pos, margin=MARGIN_M, v_max=V_MAX, a_max=A_MAX, blend=True)
    return Harness(cfg, seed=1)


def fold(h: Harness) -> tuple[Decision, Decision]:
    """Fly to a far target, then fold a second one in while cruising: both decisions."""
    h.submit(600.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    first = h.decisions[-1]
    while h.now < first.t_dep + 6.0:  # cruising
        h.step()
    h.submit(560.0, -50.0)
    h.run_until(lambda: len(h.decisions) > 1, timeout_s=10)
    second = h.decisions[-1]
    assert second.outcome == "committed", second.reason
    h.run_until(lambda: all(p.committed_r == second.r for p in h.snaps().values()), 2)
    return first, second


def test_a_midway_plan_blends_without_stopping_and_keeps_every_edge() -> None:
    h = line()
    first, d = fold(h)
    assert d.blend_s > 0 and d.t_brake == 0.0 and d.blend_from, "blended, not braked"
    assert h.snap(0).braked_transitions == 0
    assert decode(encode(d)) == d
    legs = {u: p.leg for u, p in h.snaps().items()}
    assert all(isinstance(leg.motion, Blend) for leg in legs.values())
    motion = blend_of(d, v_max=V_MAX, a_max=A_MAX)
    assert motion is not None
    edges = h.cfg.topology.edges
    r_plan = h.cfg.r_c - MARGIN_M
    dt = 0.01
    t = first.t_dep + 1.0
    prev = {u: leg.setpoint(t) for u, leg in legs.items()}
    slowest_lead = math.inf
    while t < max(leg.t_end for leg in legs.values()) + 1.0:
        t += dt
        now = {u: leg.setpoint(t) for u, leg in legs.items()}
        for u, ((x, y), (vx, vy)) in now.items():
            assert (x, y) == pytest.approx(motion.setpoint(u, t)[0], abs=1e-9), "the decided blend"
            assert math.hypot(vx, vy) <= V_MAX * (1 + 1e-6)
            (_, (px, py)) = prev[u]
            jump = math.hypot(vx - px, vy - py)
            assert jump <= A_HEADROOM * A_MAX * dt * 1.05 + 1e-9, f"velocity jump at {t:.2f}"
        for a, b in edges:
            length = math.dist(now[a][0], now[b][0])
            assert length <= r_plan + 1e-6, f"edge ({a}, {b}) {length:.2f} m at {t:.2f}"
        if d.t_dep - 0.5 <= t <= d.t_dep + d.blend_s:
            # the swarm keeps flying through the switch
            slowest_lead = min(slowest_lead, max(math.hypot(*v) for _, v in now.values()))
        prev = now
    assert slowest_lead > 1.0, f"the swarm slowed to {slowest_lead:.1f} m/s"
    # the plan arrives no later than braking to rest first would have
    assert max(leg.t_end for leg in legs.values()) <= _braked_arrival(h, d) + 1e-6


def _braked_arrival(h: Harness, d: Decision) -> float:
    """When the swarm would have arrived had it braked to rest at the fold's switch."""
    from planner.blend import course

    running = blend_of(d, v_max=V_MAX, a_max=A_MAX)
    assert running is not None
    old = running.old
    assert not isinstance(old, Blend)
    stop = brake(old, d.t_dep)
    dests = xy(h.snap(0).dests)
    return course(stop.final, dests, t_dep=stop.t_end, v_max=V_MAX, a_max=A_MAX).t_end


def test_a_hold_inside_the_window_halts_everyone_along_the_blended_path() -> None:
    h = line()
    _, d = fold(h)
    while h.now < d.t_dep + d.blend_s / 2:
        h.step()
    before = {u: leg for u, leg in h.legs.items()}
    h.handle(2, h.protos[2].edge_alarm(3, 69.5, h.now))
    h.run_until(lambda: all(h.holds[u] for u in h.protos), timeout_s=2)
    legs = dict(h.legs)
    assert all(isinstance(leg.motion, Halt) for leg in legs.values())
    t_end = max(leg.t_end for leg in legs.values())
    t_b = min(leg.motion.t_brake for leg in legs.values() if isinstance(leg.motion, Halt))
    assert t_end - t_b <= HALT_CAP * V_MAX / A_MAX + 0.1  # (a halt keeps the blend's limit)
    dt = 0.01
    t = t_b - 0.5
    prev = {u: leg.setpoint(t) for u, leg in legs.items()}
    while t < t_end + 1.0:
        t += dt
        now = {u: leg.setpoint(t) for u, leg in legs.items()}
        for u, (_, (vx, vy)) in now.items():
            (_, (px, py)) = prev[u]
            assert math.hypot(vx - px, vy - py) <= 2 * A_HEADROOM * A_MAX * dt * 1.05, t
        for a, b in h.cfg.topology.edges:
            assert math.dist(now[a][0], now[b][0]) <= h.cfg.r_c - MARGIN_M + 0.5, t
        prev = now
    for u, leg in legs.items():
        assert leg.setpoint(t_end + 1.0)[1] == (0.0, 0.0), "at rest"
        halt = leg.motion
        assert isinstance(halt, Halt)
        on_path = before[u].setpoint(halt.clock(t_end + 1.0)[0])[0]
        assert math.dist(leg.setpoint(t_end + 1.0)[0], on_path) < 1e-9, "stopped on the path"


def test_a_leg_in_a_blend_holds_into_a_halt_and_a_plan_brakes_it_on_its_line() -> None:
    h = line()
    _, d = fold(h)
    leg = h.snap(1).leg
    assert isinstance(leg.motion, Blend)
    t_mid = d.t_dep + d.blend_s / 2
    halted = leg.braked(t_mid)
    assert isinstance(halted.motion, Halt)
    assert halted.setpoint(t_mid) == leg.setpoint(t_mid)
    assert halted.braked(t_mid + 1.0) is halted, "braking later changes nothing"
    earlier = halted.braked(t_mid - 0.5)
    assert isinstance(earlier.motion, Halt) and earlier.motion.t_brake == t_mid - 0.5
    lead = halted.lead(t_mid + 1.0)
    assert lead is not None and 0 < lead[0] < V_MAX
    assert leg.lead(t_mid) == (V_MAX, math.inf), "inside the window: each end halts in v/a"
    after = d.t_dep + d.blend_s + 0.5
    # a hold after the window halts on the blend's clock still (UAVs holding either side of
    # its end stop alike), a brake the swarm plans stops the straight course (as Committed.braked)
    held = leg.braked(after)
    assert isinstance(held.motion, Halt) and held.motion.t_brake == after
    assert leg.lead(after) == (V_MAX, math.inf), "after the window: each end halts in v/a still"
    straight = leg.planned_brake(after)
    (p1, v1), (p2, v2) = straight.setpoint(after), leg.setpoint(after)
    assert straight.motion is None and [*p1, *v1] == pytest.approx([*p2, *v2], abs=1e-9)
    s = h.snap(1)  # the coordinator's brake of the committed plan, from its snapshot
    plan = Committed(s.committed_r, xy(s.dests), xy(s.starts), s.t_dep, s.t_move, s.profile)
    stop = plan.braked(after)
    assert straight.setpoint(stop.profile.t_end)[0] == pytest.approx(
        stop.position(1, stop.profile.t_end), abs=1e-9
    ), "the planned brake stops where the coordinator's does"
    assert isinstance(straight, Leg)


def test_forged_blends_are_refused() -> None:
    h = line()
    _, d = fold(h)
    p: SwarmProtocol = h.protos[2]
    now = h.now
    assert problem(p.view, d, now) is None
    moved = [(u, x + 0.5, y) if u == 4 else (u, x, y) for u, x, y in d.starts]
    cases = {
        "does not start where": msgspec.structs.replace(d, starts=moved),
        "over the limits": msgspec.structs.replace(d, blend_s=0.3),
        "without a blend": msgspec.structs.replace(d, blend_s=0.0, blend_from=[], v0=3.0),
        "without a window": msgspec.structs.replace(d, blend_s=0.0, v0=0.0),
        "do not chain": msgspec.structs.replace(
            d, blend_from=[msgspec.structs.replace(d.blend_from[0], blend_s=1.0)]
        ),
        "does not list every UAV": msgspec.structs.replace(
            d, blend_from=[msgspec.structs.replace(d.blend_from[0], starts=d.starts[:-1])]
        ),
    }
    for want, forged in cases.items():
        why = problem(p.view, forged, now)
        assert why is not None and want in why, (want, why)


def test_the_wire_bounds_every_stage() -> None:
    h = line()
    b = Bounds(-6000.0, 6000.0, -6000.0, 6000.0, frozenset(range(5)), 50.0)
    st = Stage(t_dep=h.now, t_move=10.0, starts=[(0, 0.0, 0.0)], dests=[(0, 10.0, 0.0)])
    ok = Decision(r=1, outcome="committed", target_id=1, blend_s=2.0, blend_from=[st])
    b.check(ok)
    bad = {
        "blend_from": msgspec.structs.replace(ok, blend_from=[st] * 9),
        "blend_from[0].starts[0]": msgspec.structs.replace(
            ok, blend_from=[msgspec.structs.replace(st, starts=[(9, 0.0, 0.0)])]
        ),
        "blend_from[0].dests[0].x": msgspec.structs.replace(
            ok, blend_from=[msgspec.structs.replace(st, dests=[(0, 1e7, 0.0)])]
        ),
        "v0": msgspec.structs.replace(ok, v0=400.0),
        "blend_s": msgspec.structs.replace(ok, blend_s=-1.0),
    }
    for field, msg in bad.items():
        with pytest.raises(RemoteProtocolError, match=re.escape(f"Decision.{field}")):
            b.check(msg)
    with pytest.raises(RemoteProtocolError):  # a non-finite stage never decodes
        decode(encode(ok).replace(b'"t_move":10.0', b'"t_move":1e999'))


def test_braking_stays_where_no_blend_fits_and_is_counted() -> None:
    h = line()
    h.submit(600.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    first = h.decisions[-1]
    while h.now < first.t_dep + 8.0:
        h.step()
    coord = h.protos[0]
    c = h.snap(0)
    assert c.blend is None, "the straight course"
    dests = xy(c.dests)
    back = {u: (p[0] - 500.0, p[1]) for u, p in dests.items()}  # a reversal
    starts, t_dep, _, t_brake, blend, why = coord.rounds._switch(back, h.now, h.now)
    assert blend is None and why and t_brake == h.now and t_dep > t_brake
    running = Course(xy(c.starts), dests, c.profile)
    assert starts == brake(running, h.now).final, "the new plan departs where the swarm stops"
    ahead = {u: (p[0] + 20.0, p[1] + 20.0) for u, p in dests.items()}
    *_, blend, why = coord.rounds._switch(ahead, h.now, h.now)
    assert isinstance(blend, Blend) and not why


@pytest.mark.parametrize("blend", [True, False], ids=["blending", "braking"])
def test_a_plan_departing_after_the_running_one_ends_lets_it_fly_out(blend: bool) -> None:
    """A decision made in the running plan's last seconds that departs after its end (from
    rest, as the coordinator plans it) must not cut the running plan short: every UAV flies
    it out to rest (on the demo a UAV 3.45 m short of its end, at 4.3 m/s, was set to its
    end at rest in one step, and its neighbours' monitors alarmed on the edge)."""
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    pos = {i: (60.0 * i, 0.0) for i in range(5)}
    cfg = swarm_config(topo, pos, margin=MARGIN_M, v_max=V_MAX, a_max=A_MAX, blend=blend)
    lead = 3.0  # a departure this far ahead: the next plan departs after the running one ends
    timing = dataclasses.replace(cfg.timing, departure_lead_s=lead)
    h = Harness(dataclasses.replace(cfg, timing=timing), seed=1, fly=True)
    h.submit(300.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    end = h.snap(0).leg.t_end
    while h.now < end - 2.0:
        h.step()
    flying = {u: p.leg for u, p in h.snaps().items()}
    assert any(math.hypot(*leg.setpoint(h.now)[1]) > 1.0 for leg in flying.values())
    h.submit(260.0, -40.0)
    h.run_until(lambda: h.decisions[-1].r > 1 and h.decisions[-1].outcome == "committed", 10)
    d = h.decisions[-1]
    h.run_until(lambda: all(p.committed_r == d.r for p in h.snaps().values()), 2)
    assert h.now < end < d.t_dep and d.t_brake == 0.0 and d.blend_s == 0.0, "decided in flight"
    for u, p in h.snaps().items():
        for k in range(int((d.t_dep - h.now) / 0.05)):
            t = h.now + 0.05 * k
            assert p.leg.setpoint(t)[0] == pytest.approx(flying[u].setpoint(t)[0], abs=1e-9)
        assert p.leg.setpoint(d.t_dep)[0] == pytest.approx(xy_of(d.starts)[u], abs=1e-6)
        assert p.leg.lead(h.now) == flying[u].lead(h.now), "the monitor's bound: the plan flown"
        # a hold before the departure stops the plan being flown where it is, not at its end
        assert p.leg.braked(h.now).setpoint(h.now)[0] == pytest.approx(
            flying[u].braked(h.now).setpoint(h.now)[0], abs=1e-9
        )
    # the first plan's phase ended at rest: its target is covered then, not at the next's end
    first = h.decisions[0].target_id
    h.run_until(lambda: h.now > d.t_dep, timeout_s=10)
    covered = [m for m in h.published if isinstance(m, TargetStatus) and m.status == "covered"]
    assert [m.target_id for m in covered] == [first] and end <= covered[0].t < d.t_dep


def xy_of(points: list[tuple[int, float, float]]) -> dict[int, tuple[float, float]]:
    """A decision's ``[id, x, y]`` list as a mapping."""
    return {int(u): (x, y) for u, x, y in points}


def test_a_blend_departing_later_flies_the_running_motion_until_then() -> None:
    """A blend decided ahead of its departure carries the running motion settled at it
    (:func:`planner.blend.settle`: a blend whose window ends by then is its new course),
    which is the same motion from the departure on, not before: every UAV flies the
    running motion until then (it jumped 7.9 m to the settled course's start)."""
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    pos = {i: (60.0 * i, 0.0) for i in range(5)}
    cfg = swarm_config(topo, pos, margin=MARGIN_M, v_max=V_MAX, a_max=A_MAX, blend=True)
    timing = dataclasses.replace(cfg.timing, departure_lead_s=4.0)
    h = Harness(dataclasses.replace(cfg, timing=timing), seed=1, fly=True)
    _, second = fold(h)
    assert second.blend_s > 4.0, "a window longer than the lead"
    h.run_until(lambda: h.now > second.t_dep + second.blend_s - 3.5, timeout_s=30)
    flying = {u: p.leg for u, p in h.snaps().items()}
    h.submit(540.0, 30.0)
    h.run_until(lambda: len(h.decisions) > 2, timeout_s=10)
    d = h.decisions[-1]
    h.run_until(lambda: all(p.committed_r == d.r for p in h.snaps().values()), 2)
    assert d.blend_s > 0 and d.t_dep > second.t_dep + second.blend_s > h.now, "settled ahead"
    for u, p in h.snaps().items():
        for k in range(int((d.t_dep - h.now) / 0.05)):
            t = h.now + 0.05 * k
            assert p.leg.setpoint(t)[0] == pytest.approx(flying[u].setpoint(t)[0], abs=1e-9)
        ts = [h.now + 0.1 * k for k in range(int((d.t_dep + 3.0 - h.now) / 0.1))]
        P, _ = p.leg.track(ts)
        want = [c for t in ts for c in p.leg.setpoint(t)[0]]
        assert P.reshape(-1).tolist() == pytest.approx(want, abs=1e-9)
        steps = np.linalg.norm(np.diff(P, axis=0), axis=1)
        assert float(steps.max()) <= 0.1 * V_MAX * 1.01, "no jump at the departure either"

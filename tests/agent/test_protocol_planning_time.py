"""Issue 15: the coordinator decides a departure from a fresh clock, however long it planned.

The coordinator's motion into a new plan is planned off its call
(:class:`~agent.protocol.Compute`) and comes back with the clock of its end.
Scripted through the in-memory harness, whose ``plan_s`` makes planning
"take" that long while the swarm flies on: the decided departure is still
ahead of the clock it is sent at, and every UAV flies it; fed back with the
clock of the call that asked (the way decisions were timed before), the
same blend goes out late and the participants' start check refuses it.
Results nobody asks for any more are ignored with a log.
"""

from __future__ import annotations

import math

from agent.messages import Alarm, Command, Decision
from agent.protocol import Compute, Log, SwarmProtocol
from agent.protocol.coordinator import PLAN_TRIES
from agent.protocol.motions import Move
from planner import Topology

from .harness import Harness, swarm_config

V_MAX = 12.0
A_MAX = 2.0
MARGIN_M = 5.0


def line(**kw: object) -> Harness:
    """A chain of five UAVs 60 m apart at the demo's speed and acceleration, blending."""
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    pos = {i: (60.0 * i, 0.0) for i in range(5)}
    cfg = swarm_config(topo, pos, margin=MARGIN_M, v_max=V_MAX, a_max=A_MAX, blend=True)
    return Harness(cfg, seed=1, **kw)  # type: ignore[arg-type]


def cruise(h: Harness) -> Decision:
    """Fly towards a far target and cruise: the first decision."""
    h.submit(600.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    first = h.decisions[-1]
    while h.now < first.t_dep + 6.0:
        h.step()
    return first


def next_decision(h: Harness, timeout_s: float = 30.0) -> tuple[Decision, float]:
    """Step until the coordinator sends a new decision: it, and the clock it went out at."""
    n = len(h.decisions)
    end = h.now + timeout_s
    while len(h.decisions) == n:
        assert h.now < end, "no decision"
        h.step()
    return h.decisions[-1], h.now


def bad_plans(h: Harness) -> list[Alarm]:
    return [m for m in h.published if isinstance(m, Alarm) and m.kind == "bad_plan"]


def test_a_blend_planned_for_two_seconds_departs_ahead_and_every_uav_flies_it() -> None:
    h = line()
    cruise(h)  # planned inline: the coordinator has not learnt that planning can take long
    h.plan_s = 2.0
    h.submit(560.0, -50.0)
    d, sent_at = next_decision(h)
    lead = h.cfg.timing.departure_lead_s
    assert d.outcome == "committed", d.reason
    assert d.blend_s > 0 and d.t_brake == 0.0, "still blended, not braked"
    assert d.t_dep >= sent_at + lead - 1e-9, f"departs {d.t_dep - sent_at:.2f} s after it is sent"
    coord = h.protos[h.coordinator]
    asked = [c for c in h.computed if c[0] == coord.snapshot().me]
    assert len(asked) == 3, "the first plan came back late and was planned again (once)"
    assert math.isclose(coord.snapshot().plan_s, 2.0, abs_tol=0.05)
    h.run_until(lambda: all(p.committed_r == d.r for p in h.snaps().values()), timeout_s=2)
    for _ in range(300):
        h.step()
    assert not bad_plans(h), bad_plans(h)
    assert not any(h.holds.values()), h.holds
    assert coord.snapshot().braked_transitions == 0


def test_the_same_blend_sent_from_the_asking_clock_is_refused_as_a_jump() -> None:
    h = line(stale_plans=True)
    cruise(h)
    h.plan_s = 2.0
    h.submit(560.0, -50.0)
    d, sent_at = next_decision(h)
    assert d.blend_s > 0 and d.t_dep < sent_at, "a late blend (the old timing)"
    h.run_until(lambda: bool(bad_plans(h)), timeout_s=2)
    assert any(h.holds.values()), "the participants' start check still refuses a late decision"


def test_planning_late_every_time_brakes_into_the_plan_instead() -> None:
    h = line()
    cruise(h)
    h.plan_s = 1e9  # the test feeds every result back itself
    h.submit(560.0, -50.0)
    coord = h.protos[h.coordinator]
    for k, wait_s in enumerate((1.0, 2.5, 4.5)):
        while not h.plans:
            h.step()
        (_, src, token, result, asked) = h.plans.pop()
        assert src == coord.snapshot().me and isinstance(result, Move)
        while h.now < asked + wait_s:
            h.step()
        n = len(h.decisions)
        h._feed(src, token, result, asked)
        if k < PLAN_TRIES - 1:
            assert len(h.decisions) == n and h.plans, "planned again"
    assert not h.plans
    d = h.decisions[-1]
    assert d.outcome == "committed" and d.blend_s == 0 and d.t_brake > h.now, d
    assert d.t_brake >= h.now + h.cfg.timing.departure_lead_s - 1e-9
    assert coord.snapshot().braked_transitions == 1
    h.run_until(lambda: all(p.committed_r == d.r for p in h.snaps().values()), timeout_s=2)
    for _ in range(200):
        h.step()
    assert not bad_plans(h) and not any(h.holds.values())


def _pending(h: Harness) -> tuple[SwarmProtocol, int, object, float]:
    """Start a midway round and stop at its planning job: the coordinator, token, result."""
    cruise(h)
    h.plan_s = 1e9  # never back by itself
    h.submit(560.0, -50.0)
    while not h.plans:
        h.step()
    (_, src, token, result, asked) = h.plans.pop()
    return h.protos[src], token, result, asked


def only_logs(out: list[object]) -> bool:
    return bool(out) and all(isinstance(a, Log) for a in out)


def test_unknown_stale_and_old_round_results_are_ignored_with_a_log() -> None:
    h = line()
    coord, token, result, _ = _pending(h)
    r = coord.snapshot().round_r
    assert r is not None, "the round is open"
    # unknown tokens, any payload: a log, nothing else, no exception
    for bad in (token + 1, -1, 0):
        for junk in (result, None, "junk", ValueError("x")):
            out = coord.computed(bad, junk, h.now)
            assert only_logs(out), out
    assert coord.snapshot().round_r == r, "the round goes on"
    # a hold closes the round: its result, when it comes, is for an old round
    h.handle(coord.snapshot().me, coord.receive(Command(cmd="hold"), h.now))
    assert coord.snapshot().round_r is None
    out = coord.computed(token, result, h.now + 1.0)
    assert only_logs(out), out
    assert len([d for d in h.decisions if d.r == r and d.outcome == "committed"]) == 0


def test_a_result_that_is_an_error_abandons_the_round_without_raising() -> None:
    h = line()
    coord, token, _, _ = _pending(h)
    r = coord.snapshot().round_r
    assert r is not None, "the round is open"
    out = coord.computed(token, RuntimeError("planner bug"), h.now)
    assert any(isinstance(a, Log) and "planner bug" in a.text for a in out)
    h.handle(coord.snapshot().me, out)
    assert coord.snapshot().round_r is None
    assert [d.outcome for d in h.decisions if d.r == r] == ["aborted"]


def test_a_repeated_tp3_result_asks_for_no_second_job() -> None:
    h = line()
    coord, token, _, _ = _pending(h)
    for _ in range(100):  # the root repeats its Tp3Done every retransmit_s until the decision
        h.step()
    assert not h.plans, "one job per round"
    assert coord.snapshot().round_planning == token
    assert not [a for a in coord.tick(h.now) if isinstance(a, Compute)]


def feed_after(h: Harness, wait_s: float) -> None:
    """Feed the next planning result back ``wait_s`` after it was asked for (the swarm flies on)."""
    while not h.plans:
        h.step()
    (_, src, token, result, asked) = h.plans.pop()
    while h.now < asked + wait_s:
        h.step()
    h._feed(src, token, result, asked)


def test_a_shorter_lead_after_a_slow_plan_never_departs_before_the_running_blend() -> None:
    h = line()
    cruise(h)
    h.plan_s = 1e9
    h.submit(560.0, -50.0)
    feed_after(h, 2.0)  # late: planned again, with a lead of 0.5 + 1.5 * 2 s
    feed_after(h, 0.1)
    a = h.decisions[-1]
    assert a.outcome == "committed" and a.blend_s > 0 and a.t_dep > h.now + 3.0
    h.plan_s = 0.0  # planning is quick again: the next lead is shorter than what a has left
    h.submit(540.0, 60.0)
    b, _ = next_decision(h)
    assert b.outcome == "committed", b.reason
    assert b.t_dep >= a.t_dep, "the next motion departs no earlier than the one it blends from"
    h.run_until(lambda: all(p.committed_r == b.r for p in h.snaps().values()), timeout_s=2)
    for _ in range(200):
        h.step()
    assert not bad_plans(h) and not any(h.holds.values())

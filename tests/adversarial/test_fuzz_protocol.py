"""Hypothesis over the protocol: random well-formed and malformed inputs from members and strangers.

A four-UAV line flies on ideal airframes through the sans-IO harness while a
random sequence of inputs arrives: forged round and plan messages, states at
absurd places, target statuses, leaves, alarms, commands, reconfigurations,
submissions (sane and not), and faults (link loss and return, edge alarms).
At every 10 ms step (ground truth, :func:`watch`) no watched edge exceeds
r_c and no member leaves the operating area; no exception escapes but the
documented refusal (:class:`~agent.errors.RemoteProtocolError`); and every
accepted target ends covered, given up or refused once the inputs stop and
the swarm is left alone.
"""

from __future__ import annotations

import math
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    JoinRequest,
    Leaving,
    Message,
    Reconfigure,
    RoundStart,
    State,
    TargetStatus,
    TargetSubmit,
    Tp3Done,
    encode,
)
from agent.protocol import Motion, Phase, Snapshot
from planner import Topology
from tests.agent.harness import Harness, swarm_config

AREA = [[-400, -400], [400, -400], [400, 400], [-400, 400]]
IDS = st.integers(min_value=-1, max_value=6)  # members 0..3, strangers 4..6 and -1
COORD = st.one_of(
    st.floats(min_value=-450.0, max_value=450.0),
    st.sampled_from([0.0, 1e6, -1e9, 1.7e308, -1.7e308, 399.99]),
)
TIME = st.floats(min_value=-10.0, max_value=60.0)  # relative to now
SENDER = st.one_of(st.none(), IDS, st.sampled_from(["gcs/ops", "gcs/evil"]))


def xy_list() -> st.SearchStrategy[list[tuple[int, float, float]]]:
    return st.lists(st.tuples(IDS, COORD, COORD), max_size=5)


@st.composite
def near_decision(draw: st.DrawFn, h: Harness) -> Decision:
    """A decision that lists every member, from near where they are: only the checks stop it."""
    c = h.snap(h.coordinator)
    starts = [
        (u, x + draw(st.floats(-12.0, 12.0)), y + draw(st.floats(-12.0, 12.0)))
        for u, x, y in c.dests
    ]
    shift = (draw(st.floats(-300.0, 300.0)), draw(st.floats(-300.0, 300.0)))
    spread = draw(st.floats(0.5, 1.6))
    dests = [(u, x * spread + shift[0], y * spread + shift[1]) for u, x, y in starts]
    return Decision(
        r=c.committed_r + draw(st.integers(1, 3)),
        outcome=draw(st.sampled_from(["committed", "committed", "deferred"])),
        target_id=draw(st.integers(-1, 3)),
        t_dep=h.now + draw(st.floats(0.0, 3.0)),
        t_move=draw(st.floats(0.0, 60.0)),
        starts=starts,
        dests=dests,
        waiting=draw(xy_list()),
    )


@st.composite
def messages(draw: st.DrawFn, now: float) -> Message | None:
    """Any message the wire could carry (None where the schema refuses the draw)."""
    kind = draw(st.integers(0, 15))
    r = draw(st.integers(0, 60))
    u = draw(IDS)
    x, y = draw(COORD), draw(COORD)
    t = now + draw(TIME)
    try:
        if kind == 0:
            return State(
                uav=u,
                t=t,
                phase=draw(st.sampled_from(["ready", "leaving", "hold"])),
                x=x,
                y=y,
                epoch=draw(st.integers(0, 5)),
                version=draw(st.integers(0, 3)),
            )
        if kind == 1:
            return Decision(
                r=r,
                outcome=draw(st.sampled_from(["committed", "deferred", "aborted", "topology"])),
                target_id=draw(st.integers(-1, 5)),
                t_dep=t,
                t_move=draw(st.floats(0.0, 100.0)),
                t_brake=draw(st.sampled_from([0.0, t])),
                starts=draw(xy_list()),
                dests=draw(xy_list()),
                plan_targets=draw(xy_list()),
                waiting=draw(xy_list()),
                version=draw(st.integers(0, 2)),
                members=draw(st.lists(IDS, min_size=1, max_size=5)),
                edges=draw(st.lists(st.tuples(IDS, IDS), max_size=4)),
            )
        if kind == 2:
            return TargetStatus(
                target_id=draw(st.integers(0, 5)),
                status=draw(st.sampled_from(["accepted", "covered", "given_up", "waiting"])),
                t=t,
                x=x,
                y=y,
            )
        if kind == 3:
            return Leaving(t=t, uav=u, x=x, y=y, reason="commanded")
        if kind == 4:
            kinds = ["edge", "neighbour_lost", "link_lost", "taken_over", "bad_plan"]
            return Alarm(t=t, uav=u, kind=draw(st.sampled_from(kinds)), peer=draw(IDS))
        if kind == 5:
            cmds = ["hold", "resume", "leave", "takeoff", "land", "rtl"]
            cmd = draw(st.sampled_from(cmds))
            return Command(cmd=cmd, uav=u if cmd in ("leave", "land", "rtl") else None)
        if kind == 6:
            return RoundStart(
                r=r,
                after=draw(st.integers(0, 5)),
                kind="start",
                target_id=draw(st.integers(0, 5)),
                tx=x,
                ty=y,
                base=draw(xy_list()),
                existing=draw(xy_list()),
                root=u,
            )
        if kind in (7, 8, 9):
            return Tp3Done(r=r, root=u, ok=True, dests=draw(xy_list()))
        if kind == 10:
            return Tp3Done(r=r, root=u, ok=draw(st.booleans()))
        if kind == 11:
            return HelpRequest(r=r, req=1, src=u, dst=draw(IDS), aim_x=x, aim_y=y, src_x=y, src_y=x)
        if kind == 12:
            return HelpReply(
                r=r, req=1, src=u, dst=draw(IDS), x=x, y=y, progressed=True, dests=draw(xy_list())
            )
        if kind == 13:
            return Reconfigure(
                edges=draw(st.lists(st.tuples(IDS, IDS), max_size=4)),
                request=draw(st.integers(0, 3)),
            )
        if kind == 14:
            return JoinRequest(t=t, uav=u, x=x, y=y)
        return TargetStatus(target_id=None, status="refused", t=t)
    except ValueError:
        return None


OPS = st.lists(
    st.tuples(
        st.sampled_from([0, 0, 0, 1, 1, 1, 2, 3, 4, 5, 6, 6, 7]),
        st.integers(0, 2**31),
        st.integers(1, 60),
    ),
    min_size=1,
    max_size=16,
)


def watch(h: Harness) -> None:
    """Ground truth: no watched edge over r_c, no member outside the area."""
    for u, p in h.protos.items():
        if u in h.silent or u in h.landed:
            continue
        s = p.snapshot()
        if not s.member or s.motion is Motion.RELEASED:
            continue
        here = h.position(u)
        assert h.cfg.in_area(here), f"UAV {u} at {here} outside the area"
        for v in p.guarded_neighbors(h.now):
            if v in h.landed:
                continue
            d = math.dist(here, h.position(v))
            assert d <= h.cfg.r_c + 1e-6, f"t={h.now:.2f}: edge ({u}, {v}) is {d:.2f} m"


def fresh() -> Harness:
    topo = Topology(range(4), [(0, 1), (1, 2), (2, 3)])
    pos = {i: (45.0 * i - 60.0, 0.0) for i in range(4)}
    cfg = swarm_config(topo, pos, margin=2.0, area=AREA)
    return Harness(cfg, seed=3, fly=True, check=watch)


def apply(h: Harness, op: int, seed: int, data: Any) -> None:
    """One random input."""
    u = seed % 4
    try:
        if op == 0:
            msg = data.draw(messages(h.now))
            if msg is not None:
                h.inject(msg, data.draw(SENDER))
        elif op == 1:
            sub = TargetSubmit(
                x=data.draw(COORD),
                y=data.draw(COORD),
                source=data.draw(st.sampled_from(["gcs/a", "gcs/b", "label"])),
            )
            sender = data.draw(st.sampled_from(["gcs/a", "gcs/b"]))
            _, actions = h.protos[h.coordinator].submit(sub, h.now, sender)
            h.handle(h.coordinator, actions)
        elif op == 2:
            h.handle(u, h.protos[u].link_lost(h.now))
        elif op == 3:
            h.handle(u, h.protos[u].link_restored(h.now))
        elif op == 4:
            length = data.draw(st.sampled_from([69.5, math.inf, 1e308]))
            h.handle(u, h.protos[u].edge_alarm((u + 1) % 4, length, h.now))
        elif op == 6:
            h.inject(data.draw(near_decision(h)), data.draw(st.sampled_from([None, 0, 2])))
        elif op == 7:  # the operator holds the swarm (only a resume ends that hold)
            for v in list(h.protos):
                h.handle(v, h.deliver(v, Command(cmd="hold"), "gcs/ops"))
        else:
            for v in list(h.protos):
                h.handle(v, h.deliver(v, Command(cmd="resume"), "gcs/ops"))
    except RemoteProtocolError:
        pass


def plan_problem(h: Harness, d: Decision, before: Topology) -> str | None:
    """What is wrong with a decision an agent published: a destination outside the area, an
    edge in force at its start (``before``'s) or one of its Ẽ at the destination too long.

    At the destination the bound is r_c - margin, what TP3 and Alg. 5 plan with. At the
    start it is the bound a fault hold resumes under (r_c - margin plus the arrival
    tolerance, at most r_c - guard: ``docs/interpretations.md``): a swarm rebased where it
    stands after a hold stands at its last plan only within the autopilots' tracking.
    """
    cfg = h.cfg
    starts, dests = ({u: (x, y) for u, x, y in pts} for pts in (d.starts, d.dests))
    for u, p in dests.items():
        if not cfg.in_area(p):
            return f"UAV {u}'s destination {p} lies outside the area"
    after = d.edges if d.version > 0 else before.edges
    r_plan, r_settle = cfg.r_c - cfg.margin_m, cfg.r_c - cfg.guard_m
    for where, at, edges, bound in (
        ("start", starts, before.edges, min(r_plan + cfg.timing.arrival_tolerance_m, r_settle)),
        ("destination", dests, after, r_plan),
    ):
        for a, b in edges:
            if a in at and b in at and math.dist(at[a], at[b]) > bound + 1e-6:
                length = math.dist(at[a], at[b])
                return f"edge ({a}, {b}) is {length:.2f} m at the {where}, over {bound:g} m"
    return None


def working(p: Snapshot) -> bool:
    """A member that flies the swarm's plans (not held, leaving, link-lost or landing)."""
    return bool(p.phase in (Phase.READY, Phase.MOVING))


def wait_for_work(h: Harness, accepted: set[int | None], since: int) -> None:
    """Run on until every accepted target has a final status and every member works, or
    every member that does not work has said why (an event of its own since ``since``)."""

    ended: set[int | None] = set()
    seen = 0

    def final() -> set[int | None]:
        nonlocal seen
        ended.update(
            m.target_id
            for m in h.published[seen:]
            if isinstance(m, TargetStatus) and m.status in ("covered", "given_up", "refused")
        )
        seen = len(h.published)
        return ended

    def done() -> bool:
        return accepted <= final() and all(working(p) for p in members(h))

    end = h.now + 240.0
    while not done() and h.now < end:
        h.step()
    said = {m.uav for m in h.published[since:] if isinstance(m, Event) and m.level != "info"}
    idle = [p.me for p in members(h) if not working(p)]
    unexplained = [u for u in idle if u not in said]
    assert not unexplained, f"UAV(s) {unexplained} not working ({idle}), and no event says why"
    if not idle:
        assert accepted <= final(), f"targets without a final status: {accepted - final()}"


def members(h: Harness) -> list[Snapshot]:
    """The agents still in the swarm (their snapshots): members, not released, not landed,
    not departed."""
    return [
        s
        for u, s in h.snaps().items()
        if s.member
        and s.motion is not Motion.RELEASED
        and u not in h.landed
        and u not in h.departed
    ]


@settings(
    max_examples=int(__import__("os").environ.get("TPMP_FUZZ_EXAMPLES", "100")),
    deadline=None,
    derandomize=True,  # CI runs the same examples each time; TPMP_FUZZ_EXAMPLES widens the search
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(ops=OPS, data=st.data())
def test_no_input_crashes_misleads_or_strands_the_swarm(
    ops: list[tuple[int, int, int]], data: Any
) -> None:
    h = fresh()
    for op, seed, steps in ops:
        apply(h, op, seed, data)
        for _ in range(steps):
            h.step()
    # the inputs stop; the faults clear; the operator resumes once, as the rules ask
    for u, p in h.protos.items():
        if not p.snapshot().link_ok:
            h.handle(u, p.link_restored(h.now))
    for _ in range(300):
        h.step()
    since = len(h.published)
    for u in h.protos:
        h.handle(u, h.deliver(u, Command(cmd="resume"), "gcs/ops"))
    accepted = {
        m.target_id for m in h.published if isinstance(m, TargetStatus) and m.status == "accepted"
    }
    wait_for_work(h, accepted, since)
    seen: set[bytes] = set()
    topo = h.cfg.topology
    for m in h.published:  # in the order published: each starts from the topology before it
        if isinstance(m, Decision) and (key := encode(m)) not in seen:
            seen.add(key)
            why = plan_problem(h, m, topo)
            assert why is None, f"decision r={m.r} ({m.outcome}): {why}"
            if m.version > 0:
                topo = Topology(m.members, m.edges)

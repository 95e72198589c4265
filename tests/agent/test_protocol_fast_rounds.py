"""Rounds without bid round trips (issue 16): the coordinator computes the KMA and ULMC bids.

The coordinator names the root in ``round`` and decides on the root's
``tp3_done``; no UAV bids. What the bids used to say — that each UAV is
there, in formation, planning from the latest decision — comes from the
members' states, so a missing, stale or lagging state keeps the round from
opening (or ends it), and every UAV checks that a decision sends it where
its own TP3 frame did.
"""

from __future__ import annotations

import msgspec

from agent.messages import (
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    Message,
    RoundStart,
    State,
    Tp3Done,
)
from agent.protocol import Action, Publish
from planner import Topology, anchors, coverage, elect_root, plan_target

from .harness import Harness, swarm_config


def line(k: int = 4, gap: float = 60.0, seed: int = 1) -> Harness:
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (gap * i, 0.0) for i in range(k)}
    return Harness(swarm_config(topo, pos), seed=seed)


def events(out: list[Action]) -> list[Event]:
    return [a.msg for a in out if isinstance(a, Publish) and isinstance(a.msg, Event)]


def of_round(h: Harness, r: int) -> list[Message]:
    return [m for m in h.published if getattr(m, "r", None) == r and not isinstance(m, State)]


def test_a_round_is_start_tp3_decision_with_no_bids() -> None:
    """At the far end of a line: the root is UAV 3, TP3 pulls the chain, nobody bids."""
    h = line()
    reply = h.submit(400.0, 0.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    d = h.decisions[-1]
    assert d.outcome == "committed" and d.target_id == reply.target_id
    msgs = of_round(h, d.r)
    assert {type(m) for m in msgs} <= {RoundStart, HelpRequest, HelpReply, Tp3Done, Decision}
    start = next(m for m in msgs if isinstance(m, RoundStart))
    base = {u: (x, y) for u, x, y in start.base}
    cfg = h.cfg
    cov = coverage(base, {}, cfg.r_cover)
    tau = (start.tx, start.ty)
    assert start.root == elect_root(
        cfg.topology, base, anchors(cov), tau, r_s=cfg.r_cover, r_c=cfg.r_c
    )
    assert start.root == 3
    done = next(m for m in msgs if isinstance(m, Tp3Done))
    ref = plan_target(
        cfg.topology, base, tau, {}, r_c=cfg.r_c, r_s=cfg.r_cover, margin=cfg.margin_m
    )
    assert {u: (x, y) for u, x, y in done.dests} == ref.result.destinations
    assert {u: (x, y) for u, x, y in d.dests} == ref.result.destinations
    # UAVs 0 and 1 moved, two hops and more below the root: their destinations came up
    # the tree in the help replies (HelpReply.dests), the root knows its neighbour's only
    assert all(ref.result.destinations[u] != base[u] for u in (0, 1))
    # ULMC, as every UAV would have bid it: the longest leg at v_max, departing a lead later
    far = max(
        ((base[u][0] - x) ** 2 + (base[u][1] - y) ** 2) ** 0.5
        for u, (x, y) in ref.result.destinations.items()
    )
    assert abs(d.t_move - far / cfg.v_max) < 1e-9


def test_a_coordinator_without_a_members_state_waits_then_plans() -> None:
    """No state of UAV 3 at the coordinator: no round (it does not elect blind); then one."""
    h = line()
    hide = True
    h.drop_if = lambda dst, msg: hide and dst == 0 and isinstance(msg, State) and msg.uav == 3
    for _ in range(150):  # 1.5 s: UAV 3's last state is older than neighbor_timeout_s
        h.step()
    reply = h.submit(400.0, 0.0)
    assert reply.accepted
    for _ in range(300):
        h.step()
    assert not any(isinstance(m, RoundStart) for m in h.published), "a round opened blind"
    hide = False
    h.run_until(lambda: bool(h.decisions), timeout_s=5)
    assert h.decisions[-1].outcome == "committed"


def test_a_member_behind_the_latest_decision_delays_the_next_round() -> None:
    """UAV 3 has not applied decision 1 (its state says so): round 2 waits for it."""
    h = line()
    behind = True
    h.drop_if = lambda dst, msg: behind and dst == 3 and isinstance(msg, Decision)
    h.submit(100.0, 40.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    first = h.decisions[-1]
    assert h.snap(3).committed_r < first.r
    h.settle()
    h.submit(-100.0, 40.0)
    for _ in range(300):
        h.step()
    assert not any(isinstance(m, RoundStart) and m.r > first.r for m in h.published)
    assert 3 in h.protos[0].unready(h.now)
    behind = False  # the coordinator repeats its decision; UAV 3 catches up, its state says so
    h.run_until(lambda: len(h.decisions) > 1, timeout_s=10)
    assert h.decisions[-1].outcome == "committed"
    start = next(m for m in h.published if isinstance(m, RoundStart) and m.r > first.r)
    assert start.after == first.r


def test_a_member_falling_silent_in_tp3_ends_the_round() -> None:
    """The root stops talking after the round opened: aborted once its state is stale."""
    h = line()
    h.drop_if = lambda dst, msg: isinstance(msg, RoundStart) and dst == 3
    h.submit(400.0, 0.0)
    h.step()
    h.silent.add(3)
    h.run_until(lambda: bool(h.decisions), timeout_s=5)
    d = h.decisions[-1]
    assert d.outcome == "aborted" and "[3]" in d.reason
    assert h.now - 1000.0 < h.cfg.timing.neighbor_timeout_s + 1.0


def test_a_tp3_result_must_list_every_uav_once() -> None:
    h = line()
    h.drop_if = lambda dst, msg: isinstance(msg, Tp3Done) and dst == 0
    h.submit(400.0, 0.0)
    h.run_until(lambda: h.snap(3).part_done is not None)
    done = h.snap(3).part_done
    assert done is not None and done.ok and len(done.dests) == 4
    partial = msgspec.structs.replace(done, dests=done.dests[1:])
    h.drop_if = lambda dst, msg: False
    out = h.deliver(0, partial, 3)
    refused = [e for e in events(out) if e.code == "refused"]
    assert refused and "does not list every UAV once" in refused[0].text
    assert not h.decisions
    h.run_until(lambda: bool(h.decisions), timeout_s=5)  # the root repeats the real one
    assert h.decisions[-1].outcome == "committed"


def test_a_decision_that_moves_a_uav_off_its_own_tp3_result_is_refused() -> None:
    """The root reports every destination; each UAV checks its own against its frame."""
    h = line()
    h.drop_if = lambda dst, msg: isinstance(msg, Decision) and dst == 2
    h.submit(400.0, 0.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    d = h.decisions[-1]
    p = h.protos[2]
    s = p.snapshot()
    assert s.part_r == d.r and s.part_dest is not None
    x, y = s.part_dest
    # a nanometre: within every tolerance of the decision check, but not where TP3 put us
    forged = msgspec.structs.replace(
        d, dests=[(u, x + 1e-9, y) if u == 2 else (u, a, b) for u, a, b in d.dests]
    )
    out = p.receive(forged, h.now, sender=0)
    texts = [e.text for e in events(out) if e.code == "decision_refused"]
    assert texts and "its TP3" in texts[0]
    assert p.snapshot().committed_r < d.r


def departure_lead(skew_s: float | None) -> float:
    """How long after the decision the plan departs, with UAV 3's clock ``skew_s`` ahead."""
    h = line()
    for _ in range(5):
        h.step()  # the states queued at the start are in
    if skew_s is not None:
        st = h.protos[3].state(h.now)
        h.drop_if = lambda dst, msg: dst == 0 and isinstance(msg, State) and msg.uav == 3
        h.deliver(0, msgspec.structs.replace(st, t=st.t + skew_s), 3)
    h.submit(100.0, 40.0)
    while not h.decisions:
        h.step()
    return h.decisions[-1].t_dep - h.now


def test_a_clock_ahead_delays_the_departure_as_its_bid_would_have() -> None:
    """Each UAV bid 'now + lead' by its own clock; its state's stamp says how far ahead it is."""
    lead = line().cfg.timing.departure_lead_s
    limit = line().cfg.link.clock_limit_s
    assert abs(departure_lead(None) - lead) <= 0.02
    assert abs(departure_lead(0.3) - (lead + 0.3)) <= 0.02
    assert abs(departure_lead(-0.3) - lead) <= 0.02  # a clock behind bid earlier: no change
    assert abs(departure_lead(50.0) - (lead + 2 * limit)) <= 0.02  # never past two clock limits

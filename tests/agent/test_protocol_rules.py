"""Protocol rules, scripted through the in-memory harness: aborts, holds, refusals, duplicates."""

from __future__ import annotations

import pytest

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    HelpRequest,
    JoinRequest,
    State,
    TargetStatus,
    Tp3Done,
)
from agent.protocol import Hold, Phase, Publish
from planner import Topology

from .harness import Harness, swarm_config


def line(k: int = 4, gap: float = 60.0, *, blend: bool = True) -> Harness:
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (gap * i, 0.0) for i in range(k)}
    return Harness(swarm_config(topo, pos, blend=blend), seed=1)


def test_a_silent_uav_aborts_the_round_its_target_waits_and_no_round_opens() -> None:
    h = line()
    h.silent.add(3)
    reply = h.submit(400.0, 0.0)
    assert reply.accepted
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    d = h.decisions[-1]
    assert d.outcome == "aborted" and "[3]" in d.reason
    assert not any(h.flown[u] for u in h.protos)
    statuses = [m for m in h.published if isinstance(m, TargetStatus)]
    assert [m.status for m in statuses if m.target_id == reply.target_id][-1] == "waiting"
    assert reply.target_id in h.protos[0].snapshot().waiting
    for _ in range(300):
        h.step()
    assert len(h.decisions) == 1, "no round while a member is not heard"
    assert not h.holds[2], "standing still, a silent neighbour blocks rounds; braking is moot"


def test_a_neighbour_silent_while_flying_holds_by_itself() -> None:
    h = line()
    h.submit(300.0, 0.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), 10)
    h.run_until(lambda: h.snap(2).phase is Phase.MOVING, 10)
    h.silent.add(3)
    t0 = h.now
    h.run_until(lambda: h.snap(2).phase is Phase.HOLD, 3)
    assert h.now - t0 <= h.cfg.timing.neighbor_timeout_s + 0.1
    assert h.protos[2].snapshot().hold_cause == "fault"
    h.run_until(lambda: all(h.snap(u).phase is Phase.HOLD for u in (0, 1, 2)), 2)


def test_a_round_commits_everywhere_and_everyone_flies_its_leg() -> None:
    h = line()
    h.submit(400.0, 0.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    assert h.decisions[-1].outcome == "committed"
    h.run_until(lambda: all(h.flown[u] for u in h.protos), timeout_s=2)
    legs = {u: h.flown[u][-1].leg for u in h.protos}
    assert len({leg.profile for leg in legs.values()}) == 1  # one common profile
    t_mid = legs[0].profile.t_dep + legs[0].profile.duration / 2
    mid = {u: leg.setpoint(t_mid)[0] for u, leg in legs.items()}
    assert not h.cfg.topology.violations(mid, h.cfg.r_c)


def test_an_edge_alarm_holds_the_swarm_and_resume_rebases() -> None:
    h = line()
    actions = h.protos[2].edge_alarm(3, 69.5, h.now)
    h.handle(2, actions)
    h.run_until(lambda: all(h.holds[u] for u in h.protos), timeout_s=2)
    assert all(p.phase == Phase.HOLD for p in h.snaps().values())
    h.submit(400.0, 0.0)
    for _ in range(100):
        h.step()
    assert not h.decisions  # no round while held
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="resume"), h.now))
    h.broadcast_states()
    h.run_until(
        lambda: any(d.outcome == "committed" and d.target_id != -1 for d in h.decisions), 20
    )


def test_losing_a_member_holds_everyone_and_its_neighbours_alarm() -> None:
    h = line()
    near = h.protos[1].peer_lost(2, h.now)
    far = h.protos[0].peer_lost(2, h.now)
    assert any(isinstance(a, Hold) for a in near) and any(isinstance(a, Hold) for a in far)
    alarms = [a.msg for a in near + far if isinstance(a, Publish) and isinstance(a.msg, Alarm)]
    assert [(m.uav, m.kind, m.peer) for m in alarms] == [(1, "neighbour_lost", 2)]


def test_unknown_ids_and_strangers_are_refused() -> None:
    h = line()
    p = h.protos[0]
    with pytest.raises(RemoteProtocolError, match="unknown UAV 42"):
        p.receive(State(uav=42, t=h.now, phase="ready"), h.now)
    with pytest.raises(RemoteProtocolError, match="unknown UAV 9"):
        p.receive(JoinRequest(t=h.now, uav=9, x=0.0, y=0.0), h.now)
    with pytest.raises(RemoteProtocolError, match="not a neighbour"):
        p.receive(HelpRequest(r=1, req=1, src=3, dst=0, aim_x=0, aim_y=0, src_x=0, src_y=0), h.now)


def test_a_tp3_result_comes_from_its_root_only() -> None:
    """Nobody repeats a root's ``tp3_done`` for it (the coordinator decides on it at once)."""
    h = line()
    p = h.protos[1]
    msg = Tp3Done(r=1, root=2, ok=True)
    # a stranger, the root, the coordinator
    for sender, refused in ((3, True), (2, False), (0, True)):
        out = p.receive(msg, h.now, sender=sender)
        events = [a.msg for a in out if isinstance(a, Publish) and isinstance(a.msg, Event)]
        assert any(e.code == "refused" for e in events) is refused, (sender, events)


def test_submissions_outside_the_area_duplicates_and_id_clashes() -> None:
    h = line()
    out = h.submit(99_999.0, 0.0)
    assert not out.accepted and "outside the operating area" in out.reason
    a = h.submit(100.0, 10.0, target_id=7)
    again = h.submit(100.0, 10.0, target_id=7)
    assert a.accepted and again.accepted and again.seq == a.seq and again.reason == "duplicate"
    clash = h.submit(-100.0, 10.0, target_id=7)
    assert not clash.accepted and "already used" in clash.reason


def test_only_the_coordinator_takes_targets() -> None:
    h = line()
    from agent.messages import TargetSubmit

    reply, _ = h.protos[2].submit(TargetSubmit(x=1.0, y=1.0), h.now, "gcs/ops")
    assert not reply.accepted and "UAV 0 is" in reply.reason


def test_a_uav_that_missed_the_commit_catches_up_from_the_repeats() -> None:
    h = line()
    missed = []

    def lose_first_decision(dst: int, msg: object) -> bool:
        if dst == 3 and isinstance(msg, Decision) and not missed:
            missed.append(msg)
            return True
        return False

    h.drop_if = lose_first_decision
    h.submit(200.0, 30.0)
    h.run_until(lambda: bool(h.decisions), timeout_s=10)
    assert missed and h.decisions[-1].outcome == "committed"
    h.run_until(lambda: h.snap(3).committed_r == h.decisions[-1].r, 2)
    d = h.decisions[-1]
    leg = h.flown[3][-1].leg
    assert leg.start == next((x, y) for i, x, y in d.starts if i == 3)
    assert leg.dest == next((x, y) for i, x, y in d.dests if i == 3)
    assert leg.profile == h.flown[0][-1].leg.profile


def test_a_uav_without_its_autopilot_stops_planning_and_the_swarm_holds() -> None:
    h = line()
    h.handle(2, h.protos[2].link_lost(h.now))
    h.broadcast_states()
    h.submit(200.0, 0.0)
    for _ in range(200):
        h.step()
    assert not any(d.outcome == "committed" for d in h.decisions)
    assert all(h.holds[u] for u in (0, 1, 3)), "it may be anywhere: everyone else stops"


def test_a_midway_plan_first_brakes_the_running_one_to_rest() -> None:
    h = line(5, 65.0, blend=False)  # blending (the default) brakes only where it cannot blend
    h.submit(500.0, 40.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    first = h.decisions[-1]
    while h.now < first.t_dep + 3.0:  # cruising
        h.step()
    second = h.submit(450.0, -60.0)  # while cruising to the first: a midway plan
    h.run_until(lambda: len(h.decisions) > 1, timeout_s=10)
    fold = h.decisions[-1]  # (a fixed seed, a fake clock: the same outcome every run)
    assert (fold.outcome, fold.target_id) == ("committed", second.target_id), fold
    assert fold.t_brake > 0 and fold.t_dep > fold.t_brake
    h.run_until(lambda: all(p.committed_r == fold.r for p in h.snaps().values()), 2)
    legs = {u: p.leg for u, p in h.snaps().items()}
    assert all(leg.before is not None for leg in legs.values())
    t = fold.t_brake - 1.0
    while t < fold.t_dep + 5.0:
        at = {u: leg.setpoint(t)[0] for u, leg in legs.items()}
        assert not h.cfg.topology.violations(at, h.cfg.r_c), t
        t += 0.05
    for leg in legs.values():  # at rest where one plan hands over to the next
        (p0, v0), (p1, v1) = leg.setpoint(fold.t_dep - 1e-6), leg.setpoint(fold.t_dep)
        assert max(map(abs, v0 + v1)) < 1e-3
        assert abs(p0[0] - p1[0]) < 1e-3 and abs(p0[1] - p1[1]) < 1e-3


def test_a_braked_leg_stops_on_its_line_without_a_jump() -> None:
    from agent.protocol import Leg
    from planner.ulmc import Profile

    leg = Leg((0.0, 0.0), (100.0, 0.0), Profile(0.0, 100.0, 10.0, 2.0))
    stop = leg.braked(7.5)
    assert stop.setpoint(7.5) == leg.setpoint(7.5)  # same place, same velocity when braking starts
    (x, y), v = stop.setpoint(30.0)
    assert (x, y) == (75.0, 0.0) and v == (0.0, 0.0)
    assert stop.braked(9.0) is stop  # braking again changes nothing


def test_the_next_lowest_id_takes_over_as_coordinator() -> None:
    from agent.messages import TargetSubmit

    h = line()
    h.silent.add(0)
    for u in (1, 2, 3):
        h.handle(u, h.protos[u].peer_lost(0, h.now))
    assert all(h.snap(u).coordinator == 1 for u in (1, 2, 3))
    reply, actions = h.protos[1].submit(TargetSubmit(x=100.0, y=0.0), h.now, "gcs/ops")
    assert reply.accepted  # kept, not lost: planned once the swarm is whole again
    h.handle(1, actions)
    assert any(isinstance(a, Hold) for a in h.holds[1])
    h.run_until(lambda: any(d.target_id == reply.target_id for d in h.decisions), 20)
    first, then = h.decisions[0], h.decisions[-1]
    assert (first.outcome, first.change, first.members) == ("topology", "UAV 0 left", [1, 2, 3])
    assert then.outcome == "committed" and then.version == 1  # planned by the new coordinator


def test_a_round_cut_short_by_the_coordinators_loss_keeps_its_target() -> None:
    h = line()
    reply = h.submit(300.0, 0.0)
    h.run_until(lambda: h.snap(1).part_r is not None, timeout_s=5)  # the round has started
    h.silent.add(0)  # and the coordinator dies
    for _ in range(5):
        h.step()
    assert not h.decisions
    for u in (1, 2, 3):
        h.handle(u, h.protos[u].peer_lost(0, h.now))
    assert reply.target_id in h.snap(1).pending
    h.run_until(lambda: any(d.target_id == reply.target_id for d in h.decisions), 20)
    assert h.decisions[-1].outcome == "committed"


def test_a_silence_alarm_from_before_the_decision_we_fly_is_stale() -> None:
    """The coordinator computing a change goes silent; the alarm about it may arrive after."""
    h = line()
    p = h.protos[0]
    raised = h.now
    h.step()
    h.submit(90.0, 20.0)  # a decision applied since
    h.run_until(lambda: h.snap(0).committed_r > 0, 10)
    late = Alarm(t=raised, uav=1, kind="neighbour_silent", peer=0)
    assert p.receive(late, h.now) == [] and not p.snapshot().held
    fresh = Alarm(t=h.now, uav=1, kind="neighbour_silent", peer=0)
    assert any(isinstance(a, Hold) for a in p.receive(fresh, h.now))


def test_an_agent_held_by_an_alarm_while_moving_passes_it_on() -> None:
    h = line()
    h.submit(300.0, 0.0)
    h.run_until(lambda: all(q.phase is Phase.MOVING for q in h.snaps().values()), 20)
    out = h.protos[3].receive(Alarm(t=h.now, uav=2, kind="edge", peer=3, length=69.5), h.now)
    relayed = [a.msg for a in out if isinstance(a, Publish) and isinstance(a.msg, Alarm)]
    assert [(m.uav, m.kind, m.peer) for m in relayed] == [(3, "edge", 2)]

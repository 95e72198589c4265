"""Issue 12's table, the protocol's rows, on the sans-IO harness (fake clock, in-memory bus).

Each test names its row and why it fails on the protocol before issue 12
(``git show bfb846b:agent/protocol.py``); every one passes now. The rows about
processes (a killed ``tpmp sitl``, a blackholed Zenoh link) are played here
for their protocol part: what each agent decides when its inputs stop.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    Leaving,
    State,
    TargetStatus,
    TargetSubmit,
    decode,
    encode,
)
from agent.protocol import Launch, Motion, Phase, Publish, Release, Stop, SwarmProtocol
from agent.protocol.targets import MAX_OPEN, MAX_PER_SOURCE
from planner import Topology
from tests.agent.harness import Harness, swarm_config

AREA = [[-500, -500], [500, -500], [500, 500], [-500, 500]]


def line(k: int = 4, *, fly: bool = True, **kw: object) -> Harness:
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (50.0 * i, 0.0) for i in range(k)}
    cfg = swarm_config(topo, pos, margin=2.0, area=AREA, **kw)
    return Harness(cfg, seed=7, fly=fly, check=no_long_edge)


def no_long_edge(h: Harness) -> None:
    """Ground truth at every step: no watched edge over r_c, nobody outside the area."""
    for u, p in h.protos.items():
        if u in h.silent or not p.snapshot().member:
            continue
        here = h.position(u)
        assert h.cfg.in_area(here), f"UAV {u} at {here} is outside the area"
        for v in p.guarded_neighbors(h.now):
            d = math.dist(here, h.position(v))
            assert d <= h.cfg.r_c + 1e-6, f"t={h.now:.2f}: edge ({u}, {v}) is {d:.2f} m"


def statuses(h: Harness, tid: int | None) -> list[str]:
    return [m.status for m in h.published if isinstance(m, TargetStatus) and m.target_id == tid]


def events(h: Harness, code: str) -> list[Event]:
    return [m for m in h.published if isinstance(m, Event) and m.code == code]


def all_encodable(actions: list[object]) -> None:
    for a in actions:
        if isinstance(a, Publish):
            encode(a.msg)


def covered_soon(h: Harness, x: float, y: float, timeout_s: float = 90.0) -> None:
    """The swarm still works: a fresh target is covered."""
    h.broadcast_states()
    reply = h.submit(x, y)
    assert reply.accepted, reply
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), timeout_s)


def forged_decision(h: Harness, **change: object) -> Decision:
    """The coordinator's last decision with the next round number and ``change`` applied."""
    c = h.snap(0)
    fields: dict[str, object] = {
        "r": c.committed_r + 50,
        "outcome": "committed",
        "target_id": -1,
        "t_dep": h.now + 1.0,
        "t_move": 30.0,
        "starts": list(c.dests),
        "dests": list(c.dests),
    }
    fields.update(change)
    return Decision(**fields)  # type: ignore[arg-type]


def test_row_target_at_lat_1e308_is_refused_and_nothing_dies() -> None:
    """Before: ``_refuse`` built TargetStatus(x=inf): ValueError, every agent exited."""
    h = line()
    p = h.protos[0]
    with pytest.raises(RemoteProtocolError, match="not a latitude"):  # refused on receipt
        decode(b'{"type": "submit", "v": 1, "lat": 1e308, "lon": 0.0}')
    far = TargetSubmit(lat=89.9, lon=179.9)  # finite, far away
    reply, actions = p.submit(far, h.now, "gcs/ops")
    assert not reply.accepted and "outside" in reply.reason
    all_encodable(actions)
    covered_soon(h, 120.0, 40.0)


@pytest.mark.parametrize("inside", [True, False])
def test_row_deferred_decision_naming_an_unknown_target(inside: bool) -> None:
    """Before: the coordinator looked the waiting id up in its targets: KeyError, all exited."""
    h = line()
    c = h.snap(0)
    where = (100.0, 30.0) if inside else (9000.0, 0.0)
    d = forged_decision(
        h,
        outcome="deferred",
        target_id=424242,
        waiting=[(424242, *where)],
        t_dep=c.t_dep,
        t_move=c.t_move,
        starts=list(c.starts),
    )
    h.inject(d)
    h.run_until(
        lambda: (
            all(p.committed_r == d.r for p in h.snaps().values())
            or bool(events(h, "decision_refused"))
        ),
        5,
    )
    if inside:  # consistent: the unknown target is learnt from the decision and planned
        h.run_until(lambda: "covered" in statuses(h, 424242), 90)
    else:
        assert events(h, "decision_refused")
        assert all(p.committed_r < d.r for p in h.snaps().values())
    covered_soon(h, -80.0, 60.0)


def test_row_state_at_1e308_is_refused_and_alarms_stay_encodable() -> None:
    """Before: the state was stored; the neighbour's monitor built Alarm(length=inf) and exited."""
    h = line()
    bad = State(uav=1, t=h.now, phase="ready", x=1.7e308, y=1.7e308)
    with pytest.raises(RemoteProtocolError, match="implausible"):
        h.protos[0].receive(bad, h.now)
    assert all(s.x < 1e6 for s in h.snap(0).states)
    actions = h.protos[0].edge_alarm(1, math.inf, h.now)
    all_encodable(actions)
    assert any(isinstance(a, Publish) and isinstance(a.msg, Alarm) for a in actions)


@pytest.mark.parametrize(
    ("why", "dests"),
    [
        ("1e308", lambda c: [(u, 1e308, 1e308) for u, _, _ in c]),
        ("2 km east", lambda c: [(u, x + 2000.0, y) for u, x, y in c]),
        ("apart", lambda c: [(u, x * 1.6, y) for u, x, y in c]),
    ],
)
def test_row_a_bad_decision_is_refused_by_every_agent(why: str, dests: object) -> None:
    """Before: flown as given (setpoint thread died at 1e308; 2 km out of the area; edges 80 m)."""
    h = line()
    d = forged_decision(h, dests=dests(h.snap(0).dests))  # type: ignore[operator]
    flown = {u: len(f) for u, f in h.flown.items()}
    h.inject(d)
    h.run_until(lambda: len(events(h, "decision_refused")) == len(h.protos), 5)
    assert {u: len(f) for u, f in h.flown.items()} == flown, "nobody flies it"
    assert all(p.phase is Phase.HOLD for p in h.snaps().values())
    # the fault clears by itself: the swarm resumes and covers targets again
    h.run_until(lambda: all(p.phase in (Phase.READY, Phase.MOVING) for p in h.snaps().values()), 10)
    covered_soon(h, 80.0, -50.0)


def test_row_accepted_status_outside_the_area_is_not_planned() -> None:
    """Before: ``_on_target_status`` queued it unchecked; it was planned, flown out of the area."""
    h = line()
    h.inject(TargetStatus(target_id=77, status="accepted", t=h.now, x=650.0, y=0.0))
    for _ in range(50):
        h.step()
    assert all(t[0] != 77 for p in h.snaps().values() for t in p.targets)
    assert any("outside" in e.text for e in events(h, "refused"))
    covered_soon(h, 100.0, 20.0)


def test_row_forged_leaving_strands_nobody() -> None:
    """Before: every agent recovered without UAV 2; it hovered in ``left`` forever."""
    h = line()
    forged = Leaving(t=h.now, uav=2, x=100.0, y=0.0, reason="commanded")
    h.inject(forged, sender=1)  # a known sender that is not UAV 2: refused outright
    h.inject(forged)  # no sender: it counts only once UAV 2 itself says it is leaving
    for _ in range(300):
        h.step()
    assert all(2 not in p.gone and p.version == 0 for p in h.snaps().values())
    assert events(h, "forged_leave") and h.snap(2).phase is not Phase.LEFT
    covered_soon(h, 150.0, 40.0)


def test_row_a_flood_of_submissions_is_bounded_and_a_real_target_gets_through() -> None:
    """Before: all 10,000 accepted; a legitimate target behind them waited for ever.

    The flood comes from one ground station that writes a new ``source`` on
    every submission: the limit counts the key's sender, so the label buys it
    nothing, and the real target is accepted and covered behind the flood.
    """
    h = line()
    p = h.protos[0]
    refused = accepted = 0
    for i in range(10_000):
        x, y = -400.0 + (i % 80) * 10.0, -400.0 + (i // 80 % 80) * 10.0
        sub = TargetSubmit(x=x, y=y, source=f"gcs/flood-{i}")
        reply, _ = p.submit(sub, h.now, "gcs/flood")
        accepted += reply.accepted
        refused += not reply.accepted
    assert accepted == MAX_PER_SOURCE and refused == 10_000 - MAX_PER_SOURCE
    assert p.snapshot().open_targets == MAX_PER_SOURCE < MAX_OPEN
    h.broadcast_states()
    reply, actions = p.submit(TargetSubmit(x=120.0, y=10.0, source="gcs/flood-0"), h.now, "gcs/ops")
    assert reply.accepted, reply.reason
    h.handle(0, actions)
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), 150)


def test_row_a_hold_requeues_the_rounds_target() -> None:
    """Before: a hold aborted the round with the target ``given_up``, never retried."""
    h = line()
    reply = h.submit(200.0, 60.0)
    h.run_until(lambda: h.snap(0).round_r is not None and h.snap(1).part_r is not None, 5)
    h.handle(0, h.protos[0].receive(Command(cmd="hold"), h.now))
    assert "given_up" not in statuses(h, reply.target_id)
    assert statuses(h, reply.target_id)[-1] == "waiting"
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="hold"), h.now))
    for _ in range(50):
        h.step()
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="resume"), h.now))
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), 90)


@pytest.mark.parametrize("cmd", ["land", "rtl"])
def test_row_land_or_rtl_one_uav_is_a_leave(cmd: str) -> None:
    """Before: the UAV landed outside the protocol; the coordinator was never ready again."""
    h = line(5)
    h.handle(3, h.protos[3].receive(Command(cmd=cmd, uav=3), h.now))  # type: ignore[arg-type]
    assert h.landed[3].home == (cmd == "rtl")
    note = next(m for m in h.published if isinstance(m, Leaving))
    assert note.uav == 3
    h.run_until(lambda: all(h.snap(u).version == 1 for u in (0, 1, 2, 4)), 30)
    h.silent.add(3)
    assert 3 not in h.snap(0).members
    covered_soon(h, 60.0, 60.0)


def test_row_link_lost_restored_nobody_stays_in_hold() -> None:
    """Before: ``link_lost`` set the phase but not ``held``; ``resume`` returned: HOLD for good."""
    h = line()
    h.handle(2, h.protos[2].link_lost(h.now))
    faulted = (Phase.HOLD, Phase.LINK_LOST)
    h.run_until(lambda: all(p.phase in faulted for p in h.snaps().values()), 2)
    for _ in range(100):
        h.step()
    h.handle(2, h.protos[2].link_restored(h.now))
    for u in h.protos:
        h.handle(u, h.protos[u].receive(Command(cmd="resume"), h.now))
    h.run_until(lambda: all(p.phase is Phase.READY for p in h.snaps().values()), 10)
    covered_soon(h, 100.0, -60.0)


def test_row_link_lost_then_restored_resumes_by_itself() -> None:
    """A fault hold ends once the fault has cleared, without the operator."""
    h = line()
    h.handle(1, h.protos[1].link_lost(h.now))
    for _ in range(100):
        h.step()
    h.handle(1, h.protos[1].link_restored(h.now))
    h.run_until(lambda: all(p.phase is Phase.READY for p in h.snaps().values()), 10)
    assert events(h, "resumed")


def test_row_restart_with_a_held_id_is_refused_use_join() -> None:
    """Before: it flew to its configured spot, claimed to coordinate, then hovered removed."""
    h = line()
    covered_soon(h, 90.0, 30.0)  # the swarm is flying: decisions made
    again = SwarmProtocol(dataclasses.replace(h.cfg, autostart=True), 2, now=h.now)
    out: list[object] = []
    for s in (p.state(h.now) for u, p in h.protos.items() if u != 2):
        out += again.receive(s, h.now, s.uav)
    out += again.tick(h.now + 2.0)
    stop = [a for a in out if isinstance(a, Stop)]
    assert stop and stop[0].code == 2 and "use --join" in stop[0].reason
    assert not any(isinstance(a, Launch) for a in out)


class FrozenFixes(Harness):
    """The harness with the node's state stamps: a UAV's state is stamped with its last fix.

    With its autopilot gone (``frozen``), that time stands still
    (``Node._publish_state``: ``min(now, fix time)``).
    """

    frozen: dict[int, float]

    def broadcast_states(self) -> None:
        for u, p in self.protos.items():
            vx, vy = self.velocity.get(u, (0.0, 0.0))
            t = min(self.now, getattr(self, "frozen", {}).get(u, self.now))
            self.handle(u, [Publish(p.state(t, vx=vx, vy=vy))])


def test_row_autopilots_vanish_every_accepted_target_gets_a_final_status() -> None:
    """Before: agents exited with the target still ``accepted``.

    Every agent leaves at once, and each waits for the others' states to
    confirm their leaves: states stamped with the last fix, older than the
    leaves, confirmed none, so nobody was the last one out (seen live:
    ``tests/adversarial/test_live_rows.py``).
    """
    topo = Topology(range(4), [(i, i + 1) for i in range(3)])
    cfg = swarm_config(topo, {i: (50.0 * i, 0.0) for i in range(4)}, margin=2.0, area=AREA)
    h = FrozenFixes(cfg, seed=7, fly=True, check=no_long_edge)
    reply = h.submit(300.0, 80.0)
    h.run_until(lambda: h.snap(0).round_r is not None, 5)
    h.frozen = {u: h.now for u in h.protos}
    for u in h.protos:
        h.handle(u, h.protos[u].link_lost(h.now))
    h.run_until(lambda: len(h.departed) == len(h.protos), 60)
    assert statuses(h, reply.target_id)[-1] == "given_up"


def test_row_a_cut_off_agent_brakes_by_itself_and_the_swarm_carries_on() -> None:
    """Before: nothing in the protocol noticed silence; the cut-off agent flew its leg on."""
    h = line(5)
    reply = h.submit(250.0, 100.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), 10)
    d = next(d for d in h.decisions if d.outcome == "committed")
    h.run_until(lambda: h.now > d.t_dep + 1.0, 10)
    cut = 4
    h.drop_if = lambda dst, msg: dst == cut or getattr(msg, "uav", None) == cut
    t0 = h.now
    h.run_until(lambda: h.snap(cut).phase is Phase.HOLD, 3)
    assert h.now - t0 <= h.cfg.timing.neighbor_timeout_s + 0.2
    h.run_until(lambda: all(p.phase is Phase.HOLD for p in h.snaps().values()), 3)
    for _ in range(1000):  # 10 s cut off
        h.step()
    h.drop_if = lambda dst, msg: False
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), 120)


def test_senders_must_match_what_they_claim() -> None:
    """Coordinator-only messages from another UAV, per-UAV messages from another, commands."""
    h = line()
    p = h.protos[1]
    d = forged_decision(h)
    for msg, sender in [
        (d, 3),
        (State(uav=2, t=h.now, phase="ready", x=100.0), 3),
        (Command(cmd="hold"), 2),
        (TargetStatus(target_id=5, status="accepted", t=h.now, x=1.0, y=1.0), 2),
    ]:
        out = p.receive(msg, h.now, sender)
        assert any(isinstance(a, Publish) and getattr(a.msg, "code", "") == "refused" for a in out)
    s = p.snapshot()
    assert s.committed_r < d.r and s.phase is Phase.READY and all(t[0] != 5 for t in s.targets)
    assert p.receive(Command(cmd="hold"), h.now, "gcs/ops")  # a ground station may


def test_taken_over_leaves_and_commands_the_vehicle_no_more() -> None:
    """The operator wins: Release, a leave with reason operator, no Fly/Hold afterwards."""
    h = line(5)
    out = h.protos[4].taken_over(h.now, "operator")
    h.handle(4, out)
    assert any(isinstance(a, Release) for a in out)
    flown = len(h.flown[4]), len(h.holds[4])
    h.run_until(lambda: all(h.snap(u).version == 1 for u in range(4)), 30)
    assert (len(h.flown[4]), len(h.holds[4])) == flown
    note = next(m for m in h.published if isinstance(m, Leaving))
    assert (note.uav, note.reason) == (4, "operator")


def test_a_take_over_in_flight_alarms_and_holds_everyone_then_the_swarm_recovers() -> None:
    """Issue 14: what the agent did not command is an alarm to the swarm and a leave. Taken
    mid-leg, the vehicle flies no plan any more: the others hold at once, then recover."""
    h = line(5)
    reply = h.submit(100.0, 300.0)  # the whole line must move north
    h.run_until(lambda: all(h.snap(u).motion is Motion.MOVING for u in range(5)), 30)
    moving = range(4)
    h.handle(4, h.protos[4].taken_over(h.now, "disarmed", "disarmed in flight"))
    alarm = next(m for m in h.published if isinstance(m, Alarm) and m.kind == "taken_over")
    assert alarm.uav == 4
    h.run_until(lambda: all(h.snap(u).motion is Motion.HOLD for u in moving), 2)
    h.run_until(lambda: all(h.snap(u).version == 1 for u in range(4)), 30)
    h.silent.add(4)
    assert 4 not in h.snap(0).members
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), 90)  # requeued, not lost
    no_long_edge(h)


def test_a_take_over_in_flight_alarms_the_neighbours_at_once() -> None:
    """Mode loss is the flight layer's verdict (``TakeoverWatch``, no grace: out of the
    setpoint mode, the vehicle follows no setpoint); the protocol alarms ``taken_over``, and
    its neighbours hold on the alarm itself, before its ``leaving`` state reaches them."""
    h = line()
    h.drop_if = lambda dst, msg: isinstance(msg, (State, Leaving)) and msg.uav == 3
    out = h.protos[3].taken_over(h.now, "failsafe", "mode changed to AUTO.RTL")
    alarms = [a.msg for a in out if isinstance(a, Publish) and isinstance(a.msg, Alarm)]
    assert [a.kind for a in alarms] == ["taken_over"] and h.snap(3).motion is Motion.RELEASED
    h.handle(3, out)
    h.run_until(lambda: h.snap(2).phase is Phase.HOLD, 0.1)
    assert any("taken over alarm from UAV 3" in e.text for e in events(h, "hold") if e.uav == 2)
    standby = SwarmProtocol(h.cfg, 1, now=h.now)  # on the ground: no edge, no alarm
    assert not any(
        isinstance(a, Publish) and isinstance(a.msg, Alarm)
        for a in standby.taken_over(h.now, "operator")
    )


def test_standby_waits_for_takeoff_and_autostart_does_not() -> None:
    topo = Topology(range(2), [(0, 1)])
    cfg = swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)})
    p = SwarmProtocol(cfg, 0, now=0.0)
    p.connected(0.5)
    assert p.snapshot().phase is Phase.STANDBY and p.state(1.0).phase == "standby"
    assert not any(isinstance(a, Launch) for a in p.tick(5.0))
    out = p.receive(Command(cmd="takeoff"), 6.0)
    assert any(isinstance(a, Launch) for a in out) and p.snapshot().motion is Motion.LAUNCHING
    auto = SwarmProtocol(
        swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}, autostart=True), 1, now=0.0
    )
    assert not any(isinstance(a, Launch) for a in auto.tick(1.5))  # no autopilot yet
    auto.connected(1.6)
    assert any(isinstance(a, Launch) for a in auto.tick(2.0))


def test_a_uav_without_a_swarm_returns_to_launch() -> None:
    h = line()
    h.drop_if = lambda dst, msg: dst == 3
    h.run_until(lambda: 3 in h.departed, h.cfg.timing.alone_timeout_s + 5)
    assert h.departed[3].fly_home


def test_a_plan_replaced_before_its_end_loses_none_of_its_targets() -> None:
    """Found by the fuzz test: a decision that replaced a plan before its departure, planning
    nothing (here one delivered with no sender, as the bus never does), dropped the plan's
    target; the swarm flew on with the target accepted for good. Now it is planned again."""
    h = line()
    reply = h.submit(60.0, 10.0)  # within a UAV's reach: a plan that moves nobody
    h.run_until(lambda: any(d.target_id == reply.target_id for d in h.decisions), 5)
    d = next(d for d in h.decisions if d.target_id == reply.target_id)
    assert h.now < d.t_dep and d.plan_targets
    forged = forged_decision(h, r=d.r + 1, target_id=-1, t_dep=h.now + 0.05, t_move=0.0)
    for u, p in h.protos.items():
        h.handle(u, p.receive(forged, h.now))
    assert all(p.committed_r == forged.r for p in h.snaps().values())
    h.run_until(lambda: "covered" in statuses(h, reply.target_id), 60)

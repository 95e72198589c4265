"""Issue 13's clock check (sans-IO harness): a UAV whose clock is off neither departs nor flies."""

from __future__ import annotations

from agent.messages import Alarm, Command, Event
from agent.protocol import Hold, Launch, Motion, Phase, Publish, SwarmProtocol
from planner import Topology
from tests.adversarial.test_protocol_rows import covered_soon, events, line, statuses
from tests.agent.harness import swarm_config


def said(out: list[object], code: str) -> list[Event]:
    return [
        m
        for a in out
        if isinstance(a, Publish) and isinstance(m := a.msg, Event) and m.code == code
    ]


OFF = "this computer's clock is +3.00 s off the autopilot's GPS time (limit 0.5 s)"


def test_clock_off_no_launch_from_standby_or_autostart_and_the_event_says_why() -> None:
    topo = Topology(range(2), [(0, 1)])
    p = SwarmProtocol(swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}), 0, now=0.0)
    p.connected(0.5)
    p.clock(0.6, False, OFF)
    out = p.receive(Command(cmd="takeoff"), 1.0)
    assert not any(isinstance(a, Launch) for a in out)
    assert p.snapshot().motion is Motion.STANDBY
    told = said(out, "clock_off")
    assert told and OFF in told[0].text and "takeoff refused" in told[0].text
    assert p.clock(2.0, True, "clock within 0.010 s") and p.snapshot().clock_off is None
    out = p.receive(Command(cmd="takeoff"), 2.5)
    assert any(isinstance(a, Launch) for a in out) and p.snapshot().motion is Motion.LAUNCHING

    auto = SwarmProtocol(
        swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}, autostart=True), 1, now=0.0
    )
    auto.connected(0.1)
    auto.clock(0.1, False, OFF)
    ticks = [auto.tick(1.5 + 0.5 * i) for i in range(40)]  # 1.5 .. 21 s
    assert not any(isinstance(a, Launch) for out in ticks for a in out)
    told = [e for out in ticks for e in said(out, "clock_off")]
    assert len(told) == 2, "repeated at most every 10 s"
    auto.clock(21.5, True, "clock within 0.010 s")
    assert any(isinstance(a, Launch) for a in auto.tick(22.0))


def test_clock_off_a_committed_decision_is_refused_and_the_swarm_holds() -> None:
    h = line()
    h.handle(2, h.protos[2].clock(h.now, False, OFF))
    flown = len(h.flown[2])
    h.broadcast_states()
    reply = h.submit(80.0, 60.0)
    assert reply.accepted, reply
    h.run_until(lambda: bool(events(h, "decision_refused")), 10)
    refused = events(h, "decision_refused")
    assert all(e.uav == 2 for e in refused) and "clock is off" in refused[0].text
    assert OFF in refused[0].text
    assert any(isinstance(m, Alarm) and m.kind == "bad_plan" and m.uav == 2 for m in h.published)
    h.run_until(lambda: all(p.phase is Phase.HOLD for p in h.snaps().values()), 5)
    assert len(h.flown[2]) == flown, "UAV 2 flies nothing on a wrong clock"
    assert "covered" not in statuses(h, reply.target_id)
    # the clock is back: the swarm plans and covers again
    h.handle(2, h.protos[2].clock(h.now, True, "clock within 0.010 s"))
    assert events(h, "clock_ok")
    covered_soon(h, -80.0, 60.0)


def test_a_link_gap_before_launch_is_told_not_alarmed_and_delays_the_launch() -> None:
    """On the ground a UAV is on no edge in flight: no swarm-wide alarm or hold, but no
    launch (autostart or takeoff) until its autopilot is heard again; after launch, as before."""
    topo = Topology(range(2), [(0, 1)])
    cfg = swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}, autostart=True)
    auto = SwarmProtocol(cfg, 1, now=0.0)
    auto.connected(0.1)
    out = auto.link_lost(0.5, 0.6)
    assert not any(isinstance(a, Publish) and isinstance(a.msg, Alarm) for a in out)
    assert not any(isinstance(a, Hold) for a in out)
    told = said(out, "link_lost")
    assert told and "before launch" in told[0].text and told[0].level == "warning"
    ticks = [auto.tick(1.0 + 0.5 * i) for i in range(20)]  # past startup_listen_s
    assert not any(isinstance(a, Launch) for t in ticks for a in t)
    assert said(auto.link_restored(11.0), "link_restored")
    assert any(isinstance(a, Launch) for a in auto.tick(11.5))
    out = auto.link_lost(12.0, 0.6)  # launched: the swarm holds
    assert any(isinstance(a, Publish) and isinstance(a.msg, Alarm) for a in out)

    standby = SwarmProtocol(swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}), 0, now=0.0)
    standby.connected(0.5)
    standby.link_lost(0.6, 0.0)
    out = standby.receive(Command(cmd="takeoff"), 1.0)
    assert not any(isinstance(a, Launch) for a in out)
    assert standby.snapshot().motion is Motion.STANDBY
    assert "takeoff refused" in said(out, "command")[0].text
    standby.link_restored(1.5)
    assert any(isinstance(a, Launch) for a in standby.receive(Command(cmd="takeoff"), 2.0))


def test_the_link_threshold_is_the_protocols() -> None:
    """The node reports silence and heartbeats each tick; the protocol decides the loss
    (``[mavlink] position_silence_s``) and the restoration, each once."""
    topo = Topology(range(2), [(0, 1)])
    cfg = swarm_config(topo, {0: (0.0, 0.0), 1: (40.0, 0.0)}, autostart=True)
    p = SwarmProtocol(cfg, 1, now=0.0)
    limit = cfg.link.position_silence_s
    assert p.autopilot_link(0.1, 9.0, False, heard=False) == []  # no link yet: start-up's
    assert p.autopilot_link(0.2, limit, True) == []  # at the limit: still a link
    lost = p.autopilot_link(0.3, limit + 0.01, True)
    assert said(lost, "link_lost") and not p.snapshot().link_ok
    assert p.autopilot_link(0.35, limit + 0.06, True) == []  # told once
    assert said(p.autopilot_link(0.4, 0.05, True), "link_restored") and p.snapshot().link_ok
    gone = said(p.autopilot_link(0.5, 0.05, False), "link_lost")  # heartbeats gone
    assert gone and "no heartbeat" in gone[0].text

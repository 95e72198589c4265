"""Coverage as it happens (issue 15): each UAV reports a target once, when its telemetry sees it."""

from __future__ import annotations

import math

from agent.messages import InView, TargetStatus, decode, encode
from agent.protocol import Publish, SwarmProtocol
from planner import Topology

from .harness import Harness, into_formation, swarm_config

TOPO = Topology(range(3), [(0, 1), (1, 2)])
POS = {0: (0.0, 0.0), 1: (60.0, 0.0), 2: (120.0, 0.0)}
T0 = 1000.0


def flying_uav(me: int = 1) -> SwarmProtocol:
    """UAV ``me`` of a three-UAV line, in formation, hearing its peers."""
    cfg = swarm_config(TOPO, POS)
    p = SwarmProtocol(cfg, me, now=T0)
    for u in TOPO.ids:
        p.peer_alive(u, T0)
    into_formation(p, T0, cfg)
    return p


def accept(p: SwarmProtocol, tid: int, x: float, y: float, status: str = "accepted") -> None:
    """The coordinator (UAV 0) announces target ``tid``'s status, as the wire carries it."""
    msg = decode(encode(TargetStatus(target_id=tid, status=status, t=T0, x=x, y=y)))
    p.receive(msg, T0, 0)


def reports(actions: list) -> list[InView]:
    return [a.msg for a in actions if isinstance(a, Publish) and isinstance(a.msg, InView)]


def fly_past(p: SwarmProtocol, xs: list[float], y: float = 0.0) -> list[tuple[float, InView]]:
    """Telemetry at ``(x, y)`` for each x, one tick each (0.1 s apart); the reports made."""
    out = []
    for i, x in enumerate(xs):
        now = T0 + 0.1 * (i + 1)
        p.telemetry(x, y, now, 10.0, 0.0)
        out += [(x, m) for m in reports(p.tick(now))]
    return out


def test_a_uav_flying_past_a_target_reports_it_once_at_the_first_tick_within_range() -> None:
    p = flying_uav()
    cfg = swarm_config(TOPO, POS)
    reach = cfg.r_s + cfg.timing.arrival_tolerance_m  # 50 + 3 m
    accept(p, 7, 300.0, 40.0)
    got = fly_past(p, [60.0 + i for i in range(400)])
    assert len(got) == 1
    x, m = got[0]
    first = min(x for x in (60.0 + i for i in range(400)) if math.dist((x, 0), (300, 40)) <= reach)
    assert x == first and math.dist((x - 1, 0), (300, 40)) > reach
    assert (m.target_id, m.uav, m.x, m.y) == (7, 1, first, 0.0)
    assert m.t == T0 + 0.1 * (first - 59.0)
    assert decode(encode(m)) == m  # what goes on the wire


def test_no_report_for_a_target_never_within_range() -> None:
    p = flying_uav()
    accept(p, 8, 300.0, 60.0)  # 60 m from the path: out of range
    assert fly_past(p, [60.0 + i for i in range(400)]) == []


def test_no_report_before_the_formation_nor_for_a_target_already_final() -> None:
    p = SwarmProtocol(swarm_config(TOPO, POS), 1, now=T0)
    accept(p, 3, 60.0, 10.0)
    p.telemetry(60.0, 0.0, T0 + 0.1)
    assert reports(p.tick(T0 + 0.1)) == []  # still starting: on the ground
    p = flying_uav()
    accept(p, 4, 100.0, 0.0)
    accept(p, 4, 100.0, 0.0, status="given_up")
    assert fly_past(p, [100.0]) == []


def test_reported_targets_are_forgotten_once_final() -> None:
    p = flying_uav()
    for tid in range(20):
        accept(p, tid, 60.0 + 5 * tid, 20.0)
    assert len(fly_past(p, [60.0 + i for i in range(100)])) == 20
    assert len(p.snapshot().in_view_sent) == 20
    for tid in range(20):
        accept(p, tid, 60.0 + 5 * tid, 20.0, status="covered")
    assert fly_past(p, [100.0]) == []
    assert p.snapshot().in_view_sent == ()


def test_in_a_swarm_every_covered_target_was_in_view_first_once_per_uav() -> None:
    topo = Topology(range(4), [(i, i + 1) for i in range(3)])
    h = Harness(swarm_config(topo, {i: (60.0 * i, 0.0) for i in range(4)}), seed=3, fly=True)
    reply = h.submit(420.0, 30.0)
    assert reply.accepted
    tid = reply.target_id

    def covered() -> TargetStatus | None:
        return next(
            (
                m
                for m in h.published
                if isinstance(m, TargetStatus) and m.status == "covered" and m.target_id == tid
            ),
            None,
        )

    h.run_until(lambda: covered() is not None, timeout_s=60)
    seen = [m for m in h.published if isinstance(m, InView) and m.target_id == tid]
    assert seen, "the covering UAV saw its target"
    assert len({m.uav for m in seen}) == len(seen), "one report per UAV"
    cov = covered()
    assert cov is not None and min(m.t for m in seen) <= cov.t
    reach = h.cfg.r_s + h.cfg.timing.arrival_tolerance_m
    for m in seen:
        assert math.dist((m.x, m.y), (420.0, 30.0)) <= reach
    for _ in range(100):
        h.step()
    again = [m for m in h.published if isinstance(m, InView) and m.target_id == tid]
    assert again == seen, "no repeats"

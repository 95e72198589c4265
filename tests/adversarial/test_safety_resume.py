"""A fault hold ends by itself only once the swarm stands still (issue 15, found on the mock).

A hold from cruise takes seconds to halt (``v / a``: 6 s at 12 m/s and
2 m/s²); the fault may clear long before that (``fault_clear_s``, 2 s). The
coordinator's resumption plan starts every UAV where it is, at rest: flown
while the UAVs still move, it asks each autopilot to stop dead, and each
overshoots its new setpoint by about ``v² / 2a`` (3–7 m on the mock, where
the monitor then alarmed again on real deviations of up to 25 m). So the
hold must not end while any member still moves. Ideal airframes through the
protocol (:class:`tests.agent.harness.Harness`), a chain of five at 60 m.
"""

from __future__ import annotations

import math

from agent.messages import Event
from planner import Topology
from tests.agent.harness import Harness, swarm_config


def test_a_fault_hold_from_cruise_resumes_only_at_rest() -> None:
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    pos = {i: (60.0 * i, 0.0) for i in range(5)}
    cfg = swarm_config(topo, pos, v_max=12.0, a_max=2.0)
    h = Harness(cfg, seed=3, fly=True)
    reply = h.submit(700.0, 40.0)
    assert reply.accepted, reply

    def speed(u: int) -> float:
        return math.hypot(*h.legs[u].setpoint(h.now)[1])

    h.run_until(lambda: max(speed(u) for u in h.protos) > 10.0, 60.0)  # cruising
    h.handle(2, h.protos[2].edge_alarm(3, 66.0, h.now))  # a fault: everyone holds
    h.run_until(lambda: all(p.held for p in h.snaps().values()), 2.0)
    rest = cfg.timing.rest_speed_m_s
    resumed_at: dict[int, float] = {}
    fastest_then = 0.0
    while len(resumed_at) < len(h.protos) and h.now < 1e9:
        seen = {m.uav for m in h.published if isinstance(m, Event) and m.code == "resumed"}
        for u in seen - set(resumed_at):
            resumed_at[u] = h.now
            fastest_then = max(fastest_then, *(speed(v) for v in h.protos))
        assert h.now < 2000.0, "never resumed"
        h.step()
    print(f"resumed {min(resumed_at.values()) - 1000.0:.1f} s in, fastest then {fastest_then:.2f}")
    assert fastest_then <= rest + 0.1, f"resumed while a UAV flew {fastest_then:.2f} m/s"

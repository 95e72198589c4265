"""When an agent pushes a state per position report (:class:`agent.state_push.StatePush`):
while its leg moves and while a hold halts it (a halt on a blend takes up to 14 s, over
which its neighbours' monitors judge edges that still change by its reports' age), not
at rest."""

from __future__ import annotations

from agent.node import Node
from agent.protocol.states import Motion
from planner import Topology

from .harness import Harness, swarm_config


def test_states_are_pushed_while_moving_and_halting_and_not_at_rest() -> None:
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    cfg = swarm_config(topo, {i: (60.0 * i, 0.0) for i in range(5)}, margin=5.0, v_max=12.0)
    h = Harness(cfg, seed=1, fly=True)
    assert not any(Node._fresh_states(p, h.now) for p in h.protos.values()), "all at rest"
    h.submit(-400.0, 0.0)
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    d = h.decisions[-1]
    h.run_until(lambda: h.now > d.t_dep + 8.0, timeout_s=20)  # cruising
    assert all(Node._fresh_states(p, h.now) for p in h.protos.values()), "moving"
    h.handle(2, h.protos[2].edge_alarm(3, 69.0, h.now))  # the swarm holds: everyone halts
    h.run_until(lambda: all(p.motion is Motion.HOLD for p in h.snaps().values()), 2)
    assert all(p.leg.t_end > h.now + 1.0 for p in h.snaps().values()), "still halting"
    assert all(Node._fresh_states(p, h.now) for p in h.protos.values()), "halting"
    end = max(p.leg.t_end for p in h.snaps().values())
    h.run_until(lambda: h.now > end, timeout_s=30)
    assert not any(Node._fresh_states(p, h.now) for p in h.protos.values()), "halted"

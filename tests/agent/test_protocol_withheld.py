"""A decision the coordinator's own check withholds loses nothing: its target is planned
again, and given up with a reason once its rounds failed ``MAX_ATTEMPTS`` times.

The coordinator checks each decision as every receiver would
(:func:`agent.protocol.checks.problem`) before it publishes it. The midway
target's round had taken it off the queue, so a withheld decision used to
leave it with no round and no final status for good. The check is made to
refuse a chosen target's decisions here, as a fault it may meet (say, a
plan rebuilt from the wire that rounds just past a limit).
"""

from __future__ import annotations

import pytest

from agent.messages import Decision, TargetStatus
from agent.protocol import targets
from agent.protocol.targets import MAX_ATTEMPTS
from planner import Topology

from .harness import Harness, swarm_config


def _swarm(monkeypatch: pytest.MonkeyPatch, refuse: int) -> tuple[Harness, list[int]]:
    """Five UAVs in a line; the coordinator's own check refuses target 1's first ``refuse``
    decisions. Returns the harness and the withheld rounds' numbers."""
    topo = Topology(range(5), [(i, i + 1) for i in range(4)])
    cfg = swarm_config(topo, {i: (60.0 * i, 0.0) for i in range(5)}, margin=5.0, v_max=12.0)
    h = Harness(cfg, seed=1, fly=True)
    withheld: list[int] = []
    check = targets.problem

    def problem(view: object, d: Decision, now: float) -> str | None:
        mine = view is h.protos[h.coordinator].view
        if mine and d.target_id == 1 and d.outcome != "given_up" and len(withheld) < refuse:
            withheld.append(d.r)
            return "refused by the test"
        return check(view, d, now)  # type: ignore[arg-type]

    monkeypatch.setattr(targets, "problem", problem)
    return h, withheld


def _statuses(h: Harness, tid: int) -> list[str]:
    return [m.status for m in h.published if isinstance(m, TargetStatus) and m.target_id == tid]


def test_a_withheld_midway_decision_is_planned_again(monkeypatch: pytest.MonkeyPatch) -> None:
    h, withheld = _swarm(monkeypatch, refuse=2)
    assert h.submit(400.0, 30.0, 0).accepted
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    h.run_until(lambda: h.now > h.decisions[-1].t_dep + 3.0, timeout_s=10)  # cruising
    assert h.submit(380.0, -60.0, 1).accepted  # a midway target, off the queue for its round
    h.run_until(lambda: dict(h.snap(h.coordinator).final).get(1) is not None, timeout_s=120)
    assert len(withheld) == 2, withheld
    assert dict(h.snap(h.coordinator).final)[1] == "covered", _statuses(h, 1)
    assert all(d.r not in withheld for d in h.decisions), "a withheld decision was published"


def test_a_target_whose_decisions_are_always_withheld_is_given_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    h, withheld = _swarm(monkeypatch, refuse=10**6)
    assert h.submit(400.0, 30.0, 0).accepted
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), timeout_s=10)
    assert h.submit(380.0, -60.0, 1).accepted
    h.run_until(lambda: dict(h.snap(h.coordinator).final).get(1) is not None, timeout_s=300)
    assert dict(h.snap(h.coordinator).final)[1] == "given_up"
    assert len(withheld) == MAX_ATTEMPTS
    gave_up = [m for m in h.published if isinstance(m, TargetStatus) and m.status == "given_up"]
    assert [m.target_id for m in gave_up] == [1] and "withheld" in (gave_up[0].reason or "")
    h.run_until(lambda: dict(h.snap(h.coordinator).final).get(0) == "covered", timeout_s=120)

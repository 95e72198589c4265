"""The state machine itself: one table, illegal inputs refused, the snapshot, the drawn diagram."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from agent.errors import LocalProtocolError
from agent.messages import Command
from agent.protocol import (
    Fly,
    Hold,
    Land,
    Launch,
    Membership,
    Motion,
    Phase,
    Release,
    Snapshot,
    SwarmProtocol,
)
from agent.protocol.states import HELD, MEMBERSHIP, MOTION, AgentState, HoldCause, Input
from planner import Topology

from .harness import into_formation, swarm_config

pytestmark = pytest.mark.live

ROOT = Path(__file__).resolve().parents[2]


def two() -> SwarmProtocol:
    cfg = swarm_config(Topology(range(2), [(0, 1)]), {0: (0.0, 0.0), 1: (40.0, 0.0)})
    return SwarmProtocol(cfg, 0, now=0.0)


def test_every_state_is_reachable_from_the_start() -> None:
    for table, first in ((MOTION, Motion.STARTING), (MEMBERSHIP, Membership.MEMBER)):
        seen = {first}
        grow = True
        while grow:
            new = {dst for (src, _), dst in table.items() if src in seen} - seen
            seen |= new
            grow = bool(new)
        starts = {Membership.JOINING} if table is MEMBERSHIP else set()
        assert seen | starts >= set(type(first)), set(type(first)) - seen


def test_an_illegal_input_raises_and_changes_nothing() -> None:
    s = AgentState(Membership.MEMBER)
    with pytest.raises(LocalProtocolError, match="resume is not allowed in member/starting"):
        s.apply(Input.RESUME)
    assert (s.motion, s.membership) == (Motion.STARTING, Membership.MEMBER)
    p = two()
    with pytest.raises(LocalProtocolError, match="formed is not allowed in member/starting"):
        p.formed(1.0)  # in formation before it launched
    assert p.snapshot().motion is Motion.STARTING


def test_an_operator_hold_outranks_a_fault_and_link_return_is_a_fault_hold() -> None:
    s = AgentState(Membership.MEMBER, Motion.READY)
    s.apply(Input.HOLD, HoldCause.OPERATOR)
    s.apply(Input.HOLD, HoldCause.FAULT)
    assert s.cause is HoldCause.OPERATOR and s.held
    s.apply(Input.RESUME)
    assert s.cause is HoldCause.NONE and not s.held
    s.apply(Input.LINK_LOST)
    assert s.motion in HELD
    s.apply(Input.LINK_RESTORED)
    assert (s.motion, s.cause) == (Motion.HOLD, HoldCause.FAULT)


def test_the_snapshot_is_frozen_and_says_what_the_state_is() -> None:
    p = two()
    into_formation(p, 1.0, p.view.cfg)
    snap = p.snapshot()
    assert isinstance(snap, Snapshot)
    assert (snap.membership, snap.motion, snap.phase) == (
        Membership.MEMBER,
        Motion.READY,
        Phase.READY,
    )
    assert snap.is_coordinator and snap.coordinator == 0 and snap.members == (0, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.version = 3  # type: ignore[misc]


def test_the_state_diagram_in_the_docs_is_up_to_date() -> None:
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "protocol_diagram.py"), "--check"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    doc = (ROOT / "docs" / "protocol.md").read_text()
    for (src, event), dst in MOTION.items():
        assert f"{src.value} --> {dst.value}" in doc and event.value in doc


def test_no_protocol_module_is_over_about_400_lines() -> None:
    for f in (ROOT / "agent" / "protocol").glob("*.py"):
        assert len(f.read_text().splitlines()) <= 400, f.name


PARTS = ("backing", "targets", "topology", "membership", "rounds", "coordinator", "commands")
PARTS += ("participant", "inbox", "inputs")
"""The parts in the order they may call: each is given the view and parts before it only."""


def test_the_parts_are_composed_over_the_view_and_call_downwards_only() -> None:
    import importlib
    import inspect

    classes: dict[str, type] = {}
    for name in PARTS:
        mod = importlib.import_module(f"agent.protocol.{name}")
        [cls] = [
            c for c in vars(mod).values() if inspect.isclass(c) and c.__module__ == mod.__name__
        ]
        assert cls.__bases__ == (object,), f"{cls.__name__} inherits {cls.__bases__}"
        classes[name] = cls
    assert SwarmProtocol.__bases__ == (object,)
    seen = {"SwarmView"}
    for name in PARTS:
        params = list(inspect.signature(classes[name].__init__).parameters.values())[1:]
        assert params[0].annotation == "SwarmView", name
        given = {p.annotation for p in params}
        assert given <= seen, f"{name} is given {given - seen}, a part above it"
        seen.add(classes[name].__name__)
    p = two()
    parts = [v for v in vars(p).values() if type(v) in classes.values()]
    assert len(parts) == len(PARTS) and all(part.view is p.view for part in parts)


def test_launching_is_a_motion_of_its_own_reported_as_starting() -> None:
    p = two()
    p.connected(0.5)
    assert p.snapshot().motion is Motion.STANDBY and p.state(0.6).phase == "standby"
    out = p.receive(Command(cmd="takeoff", t=1.0), 1.0)
    assert any(isinstance(a, Launch) for a in out)
    assert p.snapshot().motion is Motion.LAUNCHING and p.state(1.1).phase == "starting"
    assert not any(isinstance(a, Launch) for a in p.receive(Command(cmd="takeoff"), 1.2))
    p.formed(5.0)
    assert p.snapshot().phase is Phase.READY


def test_a_released_vehicle_is_commanded_nothing_more_and_reports_its_leave() -> None:
    p = two()
    into_formation(p, 1.0, p.view.cfg)
    out = p.taken_over(2.0, "operator", "mode LOITER")
    assert any(isinstance(a, Release) for a in out)
    assert not any(isinstance(a, (Hold, Fly, Land)) for a in out)
    s = p.snapshot()
    assert (s.motion, s.phase) == (Motion.RELEASED, Phase.LEAVING) and s.held
    for cmd in ("hold", "land", "rtl", "resume"):
        got = p.receive(Command(cmd=cmd, t=2.5), 2.5)
        assert not any(isinstance(a, (Hold, Fly, Land, Launch)) for a in got), cmd
    assert p.taken_over(3.0, "failsafe") == []  # once is all
    assert p.snapshot().motion is Motion.RELEASED and p.state(3.1).phase == "leaving"

"""Keys name their senders; messages that contradict their key are refused."""

from __future__ import annotations

import pytest

from agent.keys import Keys
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    InView,
    JoinRequest,
    Leaving,
    Message,
    Reconfigure,
    Routes,
    State,
    TargetStatus,
    Tp3Done,
)
from agent.wire import check_sender, key_of

K = Keys("s")
HELP = HelpRequest(r=1, req=1, src=3, dst=0, aim_x=0, aim_y=0, src_x=0, src_y=0)


@pytest.mark.parametrize(
    ("key", "msg", "problem"),
    [
        (K.state(3), State(uav=3, t=1, phase="ready"), None),
        (K.state(3), State(uav=4, t=1, phase="ready"), "names UAV 4 but came from UAV 3"),
        (K.routes(3), Routes(uav=2, table=[]), "names UAV 2"),
        (K.plan(3), JoinRequest(t=1, uav=3, x=0, y=0), None),
        (K.plan(3), Tp3Done(r=1, root=3, ok=True), None),
        # only its root sends it (nobody repeats it for another)
        (K.plan(3), Tp3Done(r=1, root=2, ok=True), "names UAV 2 but came from UAV 3"),
        (K.plan(3), Decision(r=1, outcome="aborted", target_id=1), None),
        (K.plan(3), Leaving(t=1, uav=1, x=0, y=0, reason="battery"), "names UAV 1"),
        (K.plan(3), Command(cmd="hold"), "does not belong on .../plan"),
        (K.events(3), Alarm(t=1, uav=3, kind="edge"), None),
        (K.events(3), Event(t=1, code="x", text="y"), None),
        (K.events(3), Event(t=1, code="x", text="y", uav=1), "names UAV 1"),
        (K.targets(3), TargetStatus(target_id=1, status="covered", t=1), None),
        (K.in_view(3), InView(target_id=1, uav=3, t=1, x=0, y=0), None),
        # a stranger (or UAV 2) cannot report UAV 3's sighting, nor on another key
        (K.in_view(2), InView(target_id=1, uav=3, t=1, x=0, y=0), "names UAV 3 but came from"),
        (K.events(3), InView(target_id=1, uav=3, t=1, x=0, y=0), "does not belong on .../events"),
        ("tpmp/s/gcs/ops/in_view", InView(target_id=1, uav=3, t=1, x=0, y=0), "not a UAV"),
        ("tpmp/t/uav/3/in_view", InView(target_id=1, uav=3, t=1, x=0, y=0), "a key of no one"),
        (K.inbox(0, 3), HELP, None),
        (K.inbox(0, 2), HELP, "names UAV 3 but came from UAV 2"),
        (K.command("ops"), Command(cmd="hold"), None),
        (K.reconfigure("ops"), Reconfigure(edges=[(0, 1)]), None),
        (K.command("ops"), Reconfigure(edges=[(0, 1)]), "does not belong on .../command"),
        ("tpmp/s/uav/3/command", Command(cmd="hold"), "from UAV 3, not a ground station"),
        ("tpmp/s/gcs/ops/state", State(uav=3, t=1, phase="ready"), "from gcs/ops, not a UAV"),
        ("tpmp/t/uav/3/state", State(uav=3, t=1, phase="ready"), "a key of no one"),
    ],
)
def test_check_sender(key: str, msg: Message, problem: str | None) -> None:
    got = check_sender(key, K.sender(key), msg, 0)
    if problem is None:
        assert got is None
    else:
        assert got is not None and problem in got


def test_an_inbox_message_for_another_uav_is_refused() -> None:
    got = check_sender(K.inbox(0, 3), 3, HELP, me=5)
    assert got == "help for UAV 0 in the inbox of UAV 5"
    reply = HelpReply(r=1, req=1, src=3, dst=0, x=0, y=0, progressed=False)
    assert check_sender(K.inbox(0, 3), 3, reply, me=0) is None


def test_every_broadcast_goes_under_the_senders_key() -> None:
    for msg in (
        State(uav=2, t=1, phase="ready"),
        Decision(r=1, outcome="aborted", target_id=1),
        TargetStatus(target_id=1, status="covered", t=1),
        Alarm(t=1, uav=2, kind="edge"),
        InView(target_id=1, uav=2, t=1, x=0, y=0),
    ):
        key, _ = key_of(K, msg, 2)
        assert K.sender(key) == 2
        assert check_sender(key, 2, msg, 0) is None
    assert key_of(K, State(uav=2, t=1, phase="ready"), 2)[1] is True  # bulk: may drop
    assert key_of(K, Alarm(t=1, uav=2, kind="edge"), 2)[1] is False  # alarms never drop
    assert key_of(K, InView(target_id=1, uav=2, t=1, x=0, y=0), 2) == (K.in_view(2), False)
    with pytest.raises(ValueError, match="not broadcast"):
        key_of(K, Command(cmd="hold"), 2)

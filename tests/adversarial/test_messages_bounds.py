"""Bounds on receipt and safe construction (issue 12): nothing implausible in, nothing bad out."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.config import load
from agent.errors import LocalProtocolError, RemoteProtocolError
from agent.geo import GeoError, to_geo, to_local
from agent.messages import (
    Alarm,
    Bounds,
    Command,
    Decision,
    Event,
    HelpReply,
    HelpRequest,
    InView,
    JoinRequest,
    Leaving,
    Message,
    MessageError,
    Reconfigure,
    RoundStart,
    Routes,
    State,
    SubmitReply,
    TargetStatus,
    TargetSubmit,
    Tp3Done,
    decode,
    encode,
)

CFG = load("config/demo.toml")
B = Bounds.from_config(CFG)
T = 1.7e9


def good() -> list[Message]:
    """One well-formed, plausible message of every type for the demo swarm."""
    return [
        State(uav=1, t=T, phase="ready", x=50.0, y=0.0, vx=8.0, covered=[1, 2]),
        State(uav=2, t=T, phase="ready", clock_offset_s=-1.7e9),  # a clock never set: 1970
        State(uav=3, t=T, phase="hold", halt_t=T - 3600.0),  # holding on its halt for an hour
        State(uav=3, t=T, phase="hold", halt_t=T + 0.4),  # its report a little older than it
        State(uav=4, t=T, phase="hold", backs=0),  # backs UAV 0's recovery
        State(uav=0, t=T, phase="hold", backs=0),  # a coordinator backs itself
        TargetSubmit(x=100.0, y=100.0),
        TargetSubmit(lat=47.4, lon=8.5),
        SubmitReply(accepted=True, target_id=3, seq=1),
        TargetStatus(target_id=3, status="accepted", t=T, x=100.0, y=100.0),
        TargetStatus(target_id=4, status="refused", t=T, x=5000.0, y=0.0, reason="outside"),
        RoundStart(
            r=1,
            after=0,
            kind="start",
            target_id=3,
            tx=100.0,
            ty=100.0,
            base=[(0, 0.0, 0.0), (1, 50.0, 0.0)],
            existing=[],
            root=0,
            plan_targets=[(2, 10.0, 10.0)],
        ),
        HelpRequest(r=1, req=1, src=1, dst=2, aim_x=0, aim_y=0, src_x=1, src_y=1),
        HelpReply(r=1, req=1, src=2, dst=1, x=3.0, y=4.0, progressed=True, dests=[(2, 3.0, 4.0)]),
        Tp3Done(r=1, root=2, ok=True, steps=3, dests=[(0, 0.0, 0.0), (1, 3.0, 4.0)]),
        Decision(
            r=1,
            outcome="committed",
            target_id=3,
            t_dep=T,
            t_move=12.0,
            starts=[(0, 0.0, 0.0)],
            dests=[(0, 10.0, 0.0)],
            plan_targets=[(3, 100.0, 100.0)],
        ),
        Decision(r=2, outcome="topology", target_id=-1, version=1, members=[0, 1], edges=[(0, 1)]),
        Command(cmd="hold"),
        Command(cmd="leave", uav=4),
        Reconfigure(edges=[(0, 1), (1, 2)], positions=[(0, 1.0, 2.0)]),
        Leaving(t=T, uav=3, x=1.0, y=2.0, reason="commanded", neighbours=[(1, "10.42.0.2")]),
        JoinRequest(t=T, uav=5, x=1.0, y=2.0),
        Event(t=T, code="refused", text="why", uav=2),
        Alarm(t=T, uav=1, kind="edge", peer=2, length=69.5),
        Routes(uav=1, table=[(0, 0), (2, 2)]),
        InView(target_id=3, uav=2, t=T, x=60.0, y=40.0),
    ]


@pytest.mark.parametrize("msg", good(), ids=lambda m: type(m).__name__)
def test_plausible_messages_pass_and_round_trip(msg: Message) -> None:
    B.check(msg)
    assert decode(encode(msg)) == msg


def test_every_message_type_has_a_check() -> None:
    from agent import messages

    assert set(messages._CHECKS) == set(Message.__args__)  # type: ignore[attr-defined]
    assert {type(m) for m in good()} == set(Message.__args__)  # type: ignore[attr-defined]


BAD: list[tuple[Message, str]] = [
    (State(uav=4, t=T, phase="ready", x=1.7e308, y=1.7e308), "State.x: 1.7e+308 m is outside"),
    (State(uav=4, t=T, phase="ready", y=-2000.0), "State.y: -2000 m is outside"),
    (State(uav=4, t=T, phase="ready", dest_x=9e9), "State.dest_x"),
    (State(uav=77, t=T, phase="ready"), "State.uav: unknown UAV 77"),
    (State(uav=1, t=T, phase="ready", vx=300.0), "State.(vx, vy)"),
    (State(uav=1, t=T, phase="ready", alt=1e6), "State.alt"),
    (State(uav=1, t=T, phase="ready", battery=50.0), "State.battery"),
    (State(uav=1, t=1e300, phase="ready"), "State.t"),
    (State(uav=1, t=T, phase="x" * 1000), "State.phase: 1000 characters"),
    (State(uav=1, t=T, phase="ready", covered=list(range(5000))), "State.covered: 5000 items"),
    (State(uav=1, t=T, phase="ready", epoch=-1), "State.epoch"),
    (State(uav=1, t=T, phase="ready", clock_offset_s=1e300), "State.clock_offset_s"),
    (State(uav=1, t=T, phase="hold", halt_t=T + 3600.0), "State.halt_t"),  # a halt to come
    (State(uav=1, t=T, phase="hold", halt_t=-1e300), "State.halt_t"),
    (State(uav=1, t=T, phase="hold", backs=77), "State.backs: unknown UAV 77"),
    (State(uav=1, t=T, phase="hold", backs=-2), "State.backs: unknown UAV -2"),
    (State(uav=1, t=T, phase="hold", backs=2**62), "State.backs: unknown UAV"),
    (TargetSubmit(x=1.0, y=2.0, target_id=-7), "TargetSubmit.target_id"),
    (TargetSubmit(x=1.0, y=2.0, source="s" * 100), "TargetSubmit.source"),
    (TargetStatus(target_id=3, status="accepted", t=T, x=650.0, y=0.0), "outside the area"),
    (TargetStatus(target_id=3, status="covered", t=T, x=1e308, y=0.0), "TargetStatus.x"),
    (TargetStatus(target_id=3, status="covered", t=T, by=9), "TargetStatus.by: unknown UAV 9"),
    (
        RoundStart(
            r=1, after=0, kind="start", target_id=3, tx=650.0, ty=0.0, base=[], existing=[], root=0
        ),
        "RoundStart.t(x, y): target at (650.0, 0.0) lies outside the area",
    ),
    (
        RoundStart(
            r=1,
            after=0,
            kind="start",
            target_id=3,
            tx=1.0,
            ty=0.0,
            base=[(9, 0.0, 0.0)],
            existing=[],
            root=0,
        ),
        "RoundStart.base[0]: unknown UAV 9",
    ),
    (
        RoundStart(
            r=1,
            after=0,
            kind="start",
            target_id=3,
            tx=1.0,
            ty=0.0,
            base=[(0, 0.0, 0.0)] * 7,
            existing=[],
            root=0,
        ),
        "RoundStart.base: 7 items, at most 6",
    ),
    (
        RoundStart(
            r=1, after=0, kind="start", target_id=3, tx=1.0, ty=1.0, base=[], existing=[], root=9
        ),
        "RoundStart.root: unknown UAV 9",
    ),
    (HelpRequest(r=1, req=1, src=1, dst=2, aim_x=1e308, aim_y=0, src_x=1, src_y=1), "aim_x"),
    (HelpRequest(r=1, req=1, src=8, dst=2, aim_x=0, aim_y=0, src_x=1, src_y=1), "src: unknown"),
    (HelpReply(r=1, req=1, src=2, dst=1, x=3.0, y=1e9, progressed=True), "HelpReply.y"),
    (
        HelpReply(r=1, req=1, src=2, dst=1, x=3.0, y=4.0, progressed=True, dests=[(9, 3.0, 4.0)]),
        "HelpReply.dests[0]: unknown UAV 9",
    ),
    (Tp3Done(r=1, root=12, ok=True), "Tp3Done.root"),
    (Tp3Done(r=1, root=2, ok=True, dests=[(0, 3.0e8, 4.0)]), "Tp3Done.dests[0].x"),
    (Tp3Done(r=1, root=2, ok=True, dests=[(0, 0.0, 0.0)] * 7), "Tp3Done.dests: 7 items"),
    (
        Decision(r=1, outcome="committed", target_id=3, dests=[(0, 1e308, 0.0)]),
        "Decision.dests[0].x: 1e+308 m is outside",
    ),
    (
        Decision(r=1, outcome="committed", target_id=3, starts=[(42, 0.0, 0.0)]),
        "Decision.starts[0]: unknown UAV 42",
    ),
    (
        Decision(r=1, outcome="deferred", target_id=3, waiting=[(5, 650.0, 0.0)]),
        "Decision.waiting[0].(x, y): target at (650.0, 0.0) lies outside the area",
    ),
    (Decision(r=1, outcome="committed", target_id=3, t_move=-1.0), "Decision.t_move"),
    (
        Decision(r=1, outcome="topology", target_id=-1, version=1, members=[0, 99]),
        "Decision.members[1]: unknown UAV 99",
    ),
    (Decision(r=1, outcome="topology", target_id=-1, edges=[(0, 9)]), "Decision.edges[0]"),
    (Decision(r=1, outcome="given_up", target_id=-2), "Decision.target_id"),
    (Command(cmd="land", uav=17), "Command.uav: unknown UAV 17"),
    (Reconfigure(edges=[(0, 1)] * 10), "Reconfigure.edges: 10 items"),
    (Reconfigure(edges=[(0, 1)], positions=[(0, 0.0, 1e12)]), "Reconfigure.positions[0].y"),
    (Leaving(t=T, uav=3, x=1e7, y=2.0, reason="battery"), "Leaving.x"),
    (Leaving(t=T, uav=3, x=1, y=2, reason="battery", neighbours=[(9, "a")]), "neighbours[0]"),
    (JoinRequest(t=T, uav=50, x=1.0, y=2.0), "JoinRequest.uav"),
    (Event(t=T, code="c", text="t" * 5000), "Event.text: 5000 characters"),
    (Alarm(t=T, uav=1, kind="edge", peer=2, length=1e300), "Alarm.length"),
    (Alarm(t=T, uav=1, kind="edge", peer=20), "Alarm.peer"),
    (Routes(uav=1, table=[(0, 70)]), "Routes.table[0]: unknown UAV 70"),
    (SubmitReply(accepted=False, reason="r" * 3000), "SubmitReply.reason"),
    (InView(target_id=3, uav=9, t=T, x=1.0, y=2.0), "InView.uav: unknown UAV 9"),
    (InView(target_id=-5, uav=1, t=T, x=1.0, y=2.0), "InView.target_id"),
    (InView(target_id=3, uav=1, t=1e300, x=1.0, y=2.0), "InView.t"),
    (InView(target_id=3, uav=1, t=T, x=1.0, y=-1e9), "InView.y"),
]


@pytest.mark.parametrize(("msg", "why"), BAD, ids=[w for _, w in BAD])
def test_implausible_messages_are_refused_naming_the_field(msg: Message, why: str) -> None:
    with pytest.raises(RemoteProtocolError) as e:
        B.check(msg)
    assert why in str(e.value)


def test_the_issue_rows_refused_on_receipt() -> None:
    """The payloads of issue 12's table, as a peer would put them, are refused with a reason."""
    with pytest.raises(RemoteProtocolError, match=r"TargetSubmit\.lat: 1e\+308 is not a latitude"):
        decode(b'{"type":"submit","lat":1e308,"lon":0}')
    with pytest.raises(RemoteProtocolError, match=r"TargetSubmit\.lon"):
        decode(b'{"type":"submit","lat":0,"lon":-181}')
    for payload, why in [
        (b'{"type":"state","uav":4,"t":1,"phase":"ready","x":1.7e308,"y":1.7e308}', "State.x"),
        (b'{"type":"state","uav":4,"t":1,"phase":"hold","backs":9}', "State.backs"),
        (
            b'{"type":"decision","r":3,"outcome":"committed","target_id":1,'
            b'"dests":[[0,1e308,0],[1,1e308,1e308]]}',
            "Decision.dests[0].x",
        ),
        (
            b'{"type":"target","target_id":9,"status":"accepted","t":1,"x":650,"y":0}',
            "outside the area",
        ),
    ]:
        with pytest.raises(RemoteProtocolError, match=why.replace("[", r"\[").replace(".", r"\.")):
            B.check(decode(payload))


def test_a_backing_that_is_no_uav_id_is_refused_by_the_schema() -> None:
    """``State.backs`` is an integer on the wire: a text, a float or null is malformed."""
    for v in (b'"0"', b"0.5", b"null", b"true"):
        with pytest.raises(RemoteProtocolError):
            decode(b'{"type":"state","uav":4,"t":1,"phase":"hold","backs":' + v + b"}")


def test_building_an_unsendable_message_is_a_local_error() -> None:
    """The coordinator's refusal of a bad target can no longer kill it: the error is catchable."""
    with pytest.raises(LocalProtocolError, match=r"TargetStatus\.x: non-finite number inf"):
        TargetStatus(target_id=1, status="refused", t=T, x=math.inf, y=0.0)
    with pytest.raises(MessageError, match=r"Decision\.dests\[1\]\.y"):
        Decision(r=1, outcome="committed", target_id=1, dests=[(0, 0.0, 0.0), (1, 0.0, math.nan)])
    with pytest.raises(MessageError, match=r"TargetSubmit\.lat"):
        TargetSubmit(lat=91.0, lon=0.0)
    # msgspec checks no types on construction: encode does, so a wrong type never leaves us
    with pytest.raises(MessageError, match=r"TargetStatus\.x: not a number: 'east'"):
        TargetStatus(target_id=1, status="covered", t=T, x="east")  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="cannot send Tp3Done"):
        encode(Tp3Done(r=1, root="two", ok=True))  # type: ignore[arg-type]
    with pytest.raises(MessageError, match="cannot send State"):
        encode(State(uav=1, t=T, phase="ready", covered=[object()]))  # type: ignore[list-item]
    # and a received payload with the same fault is a remote error, not a local one
    with pytest.raises(RemoteProtocolError, match=r"bad message: TargetSubmit\.lat: 91\.0"):
        decode(b'{"type":"submit","lat":91.0,"lon":0}')
    with pytest.raises(RemoteProtocolError, match="Number out of range"):
        decode(b'{"type":"target","target_id":1,"status":"refused","t":1,"x":-1e999}')


def test_geo_refuses_what_is_no_place() -> None:
    o = CFG.origin
    for lat, lon in [(1e308, 0.0), (90.5, 0.0), (-91.0, 0.0), (0.0, 180.5), (math.nan, 0.0)]:
        with pytest.raises(GeoError):
            to_local(o, lat, lon)
    for x, y in [(0.0, 1e308), (math.inf, 0.0), (0.0, math.nan), (0.0, 2.0e7)]:
        with pytest.raises(GeoError):
            to_geo(o, x, y)
    lat, lon = to_geo(o, 1.0e6, -1.0e6)
    assert -90 <= lat <= 90 and -180 <= lon <= 180


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(x=finite, y=finite, vx=finite, t=finite, uav=st.integers(-(2**63), 2**63 - 1))
def test_any_state_payload_decodes_and_checks_or_is_refused(
    x: float, y: float, vx: float, t: float, uav: int
) -> None:
    """Whatever numbers a peer puts, decode + check either pass a sane state or raise Remote."""
    payload = (
        (
            b'{"type":"state","uav":%d,"t":%r,"phase":"ready","x":%r,"y":%r,"vx":%r}'
            % (uav, t, x, y, vx)
        )
        .replace(b"inf", b"1e999")
        .replace(b"nan", b"0e999999")
    )
    try:
        msg = decode(payload)
        B.check(msg)
    except RemoteProtocolError:
        return
    assert isinstance(msg, State)
    assert B.plausible(msg.x, msg.y) and msg.uav in B.uav_ids
    assert math.dist((0.0, 0.0), (msg.x, msg.y)) < 1e4  # an edge length is always finite

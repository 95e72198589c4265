"""Coverage as it happens at the ground station (issue 15): ``in_view`` beside ``covered``."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from rich.console import Console

from agent.keys import Keys
from agent.messages import Alarm, Command, Event, InView, Routes, State, TargetStatus, encode
from experiments.scenario import Scenario, TargetSpec, UavSpec
from gcs import demo
from gcs.local import GroundTruth, free_port_base
from gcs.plot import plot
from gcs.record import Recorder
from gcs.session import Session, SwarmInfo
from gcs.view import SwarmView, snapshot

pytestmark = pytest.mark.live

AREA = ((-500.0, -500.0), (500.0, -500.0), (500.0, 500.0), (-500.0, 500.0))


def info(port: int = 1) -> SwarmInfo:
    return SwarmInfo(
        name="seen",
        origin=(47.0, 8.0, 0.0),
        r_c=70.0,
        r_s=50.0,
        area=AREA,
        edges=((0, 1), (1, 2)),
        uavs=(0, 1, 2),
        endpoints=(f"tcp/127.0.0.1:{port}",),
        addresses={},
    )


def status(tid: int, what: str, t: float, by: int | None = None) -> TargetStatus:
    return TargetStatus(target_id=tid, status=what, t=t, x=100.0 * tid, y=0.0, by=by)  # type: ignore[arg-type]


def test_the_view_keeps_the_first_sighting_and_covered_from_the_coordinator() -> None:
    v = SwarmView((0, 1, 2), ((0, 1), (1, 2)), 70.0)
    v.add(1.0, status(1, "accepted", 1.0))
    v.add(1.0, status(2, "accepted", 1.0))
    assert v.status(1) == "accepted"
    v.add(5.0, InView(target_id=1, uav=2, t=5.0, x=60.0, y=0.0))
    v.add(5.1, InView(target_id=1, uav=1, t=4.5, x=55.0, y=0.0))  # earlier, heard later
    v.add(5.2, InView(target_id=1, uav=0, t=6.0, x=50.0, y=0.0))
    v.add(5.3, InView(target_id=2, uav=9, t=2.0, x=0.0, y=0.0))  # not of this swarm
    assert v.in_view[1].uav == 1 and v.in_view[1].t == 4.5
    assert 2 not in v.in_view
    assert v.status(1) == "in_view" and v.count("in_view") == 1 and v.count("accepted") == 1
    snap = snapshot(v, 6.0)
    t1 = next(t for t in snap["targets"] if t["id"] == 1)
    assert (t1["status"], t1["in_view_t"], t1["in_view_by"]) == ("in_view", 4.5, 1)
    assert snap["counts"]["in_view"] == 1
    v.add(9.0, status(1, "covered", 9.0, by=2))
    assert v.status(1) == "covered" and v.in_view[1].t == 4.5  # both times kept
    t1 = next(t for t in snapshot(v, 9.0)["targets"] if t["id"] == 1)
    assert (t1["status"], t1["t"], t1["by"], t1["in_view_t"]) == ("covered", 9.0, 2, 4.5)


def test_the_demo_summary_gives_both_coverage_times(tmp_path: Path) -> None:
    sc = Scenario(
        r_s=50.0,
        r_c=70.0,
        v_max=12.0,
        uavs=(UavSpec(0, 0.0, 0.0), UavSpec(1, 60.0, 0.0), UavSpec(2, 120.0, 0.0)),
        edges=((0, 1), (1, 2)),
        targets=(TargetSpec(1, 100.0, 0.0, 0.0), TargetSpec(2, 200.0, 0.0, 2.0)),
    )
    truth = GroundTruth.__new__(GroundTruth)  # its samples only: no sockets
    truth.info = info()
    truth.samples = [(t, u, 60.0 * u + t, 0.0) for t in (10.0, 20.0, 30.0) for u in (0, 1, 2)]
    swarm = SimpleNamespace(truth=truth, info=truth.info)
    v = SwarmView((0, 1, 2), ((0, 1), (1, 2)), 70.0)
    submitted = {1: 10.0, 2: 12.0}
    for msg in (
        status(1, "accepted", 10.0),
        status(2, "accepted", 12.0),
        InView(target_id=1, uav=1, t=9.0, x=60.0, y=0.0),  # in view before it was sent: 0 s
        InView(target_id=2, uav=2, t=16.0, x=150.0, y=0.0),
        status(1, "covered", 20.0, by=1),
        status(2, "covered", 30.0, by=2),
    ):
        v.add(msg.t, msg)
    from gcs.view import TopologyTimeline

    r = demo._metrics(sc, swarm, v, TopologyTimeline(((0, 1), (1, 2))), submitted, [])  # type: ignore[arg-type]
    assert r["mean_coverage_time_s"] == (10.0 + 18.0) / 2
    assert r["mean_in_view_time_s"] == (0.0 + 4.0) / 2 and r["in_view"] == 2.0
    r["wall_s"] = 30.0
    console = Console(record=True, width=200)
    demo._summary(console, sc, r, tmp_path, tmp_path / "demo.png")
    text = console.export_text()
    assert "mean coverage time 14.0 s (phase end), 2.0 s (in view; 2 targets seen)" in text
    assert json.loads(json.dumps(r))["mean_in_view_time_s"] == 2.0


def test_the_plot_marks_the_first_sightings(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.jsonl")
    for t in range(10):
        for u in (0, 1, 2):
            rec.truth(float(t), u, 60.0 * u + 10.0 * t, 0.0)
    rec.write(1.0, "tpmp/seen/uav/0/targets", status(2, "accepted", 1.0))
    rec.write(4.0, "tpmp/seen/uav/2/in_view", InView(target_id=2, uav=2, t=4.0, x=160.0, y=0.0))
    rec.write(7.0, "tpmp/seen/uav/0/targets", status(2, "covered", 7.0, by=2))
    rec.close()
    got = plot(tmp_path / "r.jsonl", info(), tmp_path / "p.png")
    assert got["in_view"] == 1.0 and got["covered"] == 1.0
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_the_ground_station_believes_only_what_a_key_may_carry_from_its_owner() -> None:
    """A peer (no access control here) puts every kind on wrong keys or in another's name.

    The ground station checks what the agents check (:func:`agent.wire.check_sender`): each
    forged sample is kept raw for the recording and shown nowhere; the genuine ones count.
    """
    port = free_port_base(1, socket.SOCK_STREAM)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    k = Keys("seen")
    sight = InView(target_id=5, uav=1, t=1.0, x=0.0, y=0.0)
    forged = [
        (k.in_view(2), sight),  # UAV 2 speaks for 1
        (k.events(1), sight),  # not its key
        (k.in_view("ops"), sight),  # no UAV's key
        (k.state(2), State(uav=1, t=1.0, phase="ready", x=500.0)),  # a position put for UAV 1
        (k.summary(0), State(uav=1, t=1.0, phase="ready")),
        (k.routes(2), Routes(uav=0, table=[(1, 1)])),
        (k.events(2), Alarm(t=1.0, uav=0, kind="edge", peer=1, length=80.0)),
        (k.events(0), Event(t=1.0, code="leaving", text="UAV 1 leaves", uav=1)),
        (k.plan(2), Command(cmd="land")),  # a command is a ground station's
        (k.command("ops"), status(5, "covered", 1.0)),  # target news on a command key
    ]
    genuine = [
        (k.in_view(2), InView(target_id=5, uav=2, t=2.0, x=1.0, y=1.0)),
        (k.state(1), State(uav=1, t=2.0, phase="ready", x=10.0)),
        (k.events(0), Event(t=2.0, code="hold", text="hold", uav=0)),
        (k.command("ops"), Command(cmd="hold")),
    ]
    peer = zenoh.open(conf)
    try:
        with Session(info(port)) as s:
            heard: list = []
            deadline = time.time() + 20
            forged_keys = {key for key, _ in forged}

            def all_heard() -> bool:
                raw = {(key, r) for _, key, m, r in heard if m is None}
                believed = [m for _, _, m, _ in heard]
                return {(key, encode(m)) for key, m in forged} <= raw and all(
                    m in believed for _, m in genuine
                )

            while not all_heard():  # samples may be dispatched out of order: wait for them all
                assert time.time() < deadline, "the samples never all arrived"
                for key, msg in [*forged, *genuine]:
                    peer.put(key, encode(msg))
                heard += s.drain(0.2)
            v = SwarmView((0, 1, 2), ((0, 1), (1, 2)), 70.0)
            for t, _, m, _ in heard:
                if m is not None:
                    v.add(t, m)
            believed = [m for _, _, m, _ in heard if m is not None]
            assert all(m in [g for _, g in genuine] for m in believed), believed
            refused = {key for _, key, m, raw in heard if m is None and raw}
            assert refused == forged_keys  # kept raw, for the recording
            assert v.in_view[5].uav == 2
            assert v.states[1].x == 10.0 and 0 not in v.states and 2 not in v.states
    finally:
        peer.close()

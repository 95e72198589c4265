"""Recordings survive two writer threads and read back what was written."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from agent.messages import State
from gcs.record import Recorder, read
from gcs.session import GcsError


def test_two_threads_write_whole_lines(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.jsonl")

    def truth() -> None:
        for i in range(5000):
            rec.truth(float(i), i % 7, 1.0 * i, -2.0 * i)

    t = threading.Thread(target=truth)
    t.start()
    for i in range(5000):
        rec.write(float(i), "tpmp/x/uav/1/state", State(uav=1, t=float(i), phase="ready"))
    rec.write(1.0, "tpmp/x/plan", None, b"\xff\x00garbage")
    t.join()
    rec.close()
    lines = list(read(tmp_path / "r.jsonl"))
    assert len(lines) == rec.lines == 10_001
    assert sum(1 for _, k, _ in lines if k == "truth") == 5000
    assert sum(1 for _, _, m in lines if isinstance(m, State)) == 5000
    assert any(k == "tpmp/x/plan" and m is None for _, k, m in lines)  # kept, undecoded


def test_a_damaged_recording_is_refused_with_its_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.jsonl"
    p.write_text('{"t": 1, "key": "truth", "msg": {"uav": 1, "x": 0, "y": 0}}\n{"t": 2, "ke\n')
    with pytest.raises(GcsError, match=r"bad\.jsonl:2: not a recording line"):
        list(read(p))


def test_the_plot_follows_topology_changes(tmp_path: Path) -> None:
    """A UAV that leaves and flies home is no edge of the plot's Ẽ; the new link is."""
    from agent.messages import Decision, Leaving
    from gcs.plot import plot
    from gcs.session import SwarmInfo
    from gcs.view import TopologyTimeline

    info = SwarmInfo(
        name="x",
        origin=(47.0, 8.0, 0.0),
        r_c=70.0,
        r_s=50.0,
        area=((-500.0, -500.0), (500.0, -500.0), (500.0, 500.0), (-500.0, 500.0)),
        edges=((0, 1), (1, 2)),
        uavs=(0, 1, 2, 3),  # 3 is a reserve that never flies
        endpoints=(),
        addresses={},
    )
    rec = Recorder(tmp_path / "r.jsonl")
    for i in range(100):
        t = float(i)
        x1 = 60.0 + (8.0 * (i - 40) if i > 40 else 0.0)  # 1 leaves at t = 40 and flies off
        x2 = 120.0 - (0.5 * (i - 40) if 40 < i <= 60 else (10.0 if i > 60 else 0.0))
        for u, x in ((0, 0.0), (1, x1), (2, x2)):
            rec.truth(t, u, x, 0.0)
    rec.write(40.0, "tpmp/x/plan", Leaving(t=40.0, uav=1, x=60.0, y=0.0, reason="commanded"))
    d = Decision(
        r=5, outcome="topology", target_id=-1, t_switch=60.0, version=1,
        members=[0, 2], edges=[(0, 2)], change="UAV 1 left",
    )  # fmt: skip
    rec.write(45.0, "tpmp/x/plan", d)
    rec.close()
    figures = plot(tmp_path / "r.jsonl", info, tmp_path / "p.png")
    # 60 m edges until UAV 1 leaves and flies 470 m away; then (0, 2) at about 110 m
    assert 110.0 <= figures["longest_edge"] <= 110.5
    assert (tmp_path / "p.png").stat().st_size > 10_000
    tl = TopologyTimeline(info.edges)
    tl.add(d)
    tl.out(1, 40.0)
    assert tl.edges_at(39.0) == [(0, 1), (1, 2)]
    assert tl.edges_at(50.0) == []  # both edges were 1's; (0, 2) is not in force yet
    assert tl.edges_at(61.0) == [(0, 2)]

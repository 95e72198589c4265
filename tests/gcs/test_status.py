"""`tpmp gcs status`: JSON lines for scripts, and a table that stays whole off a terminal."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.messages import State, TargetStatus
from gcs.cli import _console, _status_table
from gcs.local import LocalSwarm
from gcs.session import Session
from gcs.view import SwarmView, snapshot
from tests.agent.swarm_proc import climb_fast, small_swarm

pytestmark = pytest.mark.live


def tpmp(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", *args], capture_output=True, text=True, timeout=timeout
    )


def a_view() -> SwarmView:
    view = SwarmView((0, 1, 2), ((0, 1), (1, 2)), 70.0)
    t = time.time()
    view.add(t, State(uav=0, t=t, phase="ready", mode="OFFBOARD", battery=0.87, x=-123.45,
                      y=456.78, vx=3.0, vy=0.0, dest_x=-200.5, dest_y=400.25,
                      clock_offset_s=-0.0123))  # fmt: skip
    view.add(t, State(uav=1, t=t, phase="moving", mode="OFFBOARD", x=-60.0, y=456.78))
    view.add(t, State(uav=2, t=t, phase="ready", mode="OFFBOARD", x=7.0, y=456.78))
    view.add(t, TargetStatus(target_id=4, status="waiting", t=t, x=1, y=2, reason="no root"))
    view.add(t, TargetStatus(target_id=None, status="refused", t=t, x=9e3, reason="outside"))
    return view


def test_the_table_is_not_cut_when_stdout_is_not_a_terminal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    view = a_view()
    table = _status_table(view, time.time())
    _console(table).print(table)
    out = capsys.readouterr().out
    assert "…" not in out
    assert " -123.5   456.8" in out and " -200.5   400.2" in out  # position, destination
    assert "0:63" in out and "2:67" in out  # UAV 1's edge lengths, whole
    assert "-0.012 s" in out  # UAV 0's clock against its autopilot's GPS time; the others "?"
    assert max(len(line) for line in out.splitlines()) > 80  # wider than rich's fallback


def test_snapshot_fields() -> None:
    snap = snapshot(a_view(), time.time(), name="demo", margin_m=5.0)
    json.dumps(snap)  # plain JSON values only
    u0 = snap["uavs"][0]
    assert u0["id"] == 0 and u0["x"] == -123.45 and u0["battery"] == 0.87
    assert u0["heading_deg"] == 90.0  # flying east
    assert snap["uavs"][1]["battery"] is None  # not reported
    assert u0["clock_offset_s"] == -0.012 and snap["uavs"][1]["clock_offset_s"] is None
    bands = {(e["a"], e["b"]): (e["length_m"], e["band"]) for e in snap["edges"]}
    assert bands == {(0, 1): (63.45, "ok"), (1, 2): (67.0, "amber")}
    assert snap["counts"] == {
        "waiting": 1, "accepted": 0, "in_view": 0, "covered": 0, "given_up": 0, "refused": 1,
    }  # fmt: skip
    assert snap["targets"][0]["reason"] == "no root" and snap["refused"][0]["reason"] == "outside"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_status_json_and_plain_table_against_a_live_swarm(tmp_path: Path) -> None:
    sw = LocalSwarm(small_swarm(3, 5), tmp_path / "swarm", area_half_m=300.0)
    climb_fast(sw.files.sitl, "px4")  # the take-off is not the point
    with sw:
        swarm = str(sw.files.swarm)
        with Session(sw.info, connect_timeout_s=30) as s:
            s.wait_for_swarm()
            ready: set[int] = set()
            deadline = time.time() + 90
            while len(ready) < 3 and time.time() < deadline:
                ready |= {
                    m.uav for _, _, m, _ in s.drain(0.2) if isinstance(m, State)
                    and m.phase == "ready"
                }  # fmt: skip
            assert len(ready) == 3, sw.log_tails()

        r = tpmp("gcs", "--swarm", swarm, "status", "--once", "--json")
        assert r.returncode == 0, r.stdout + r.stderr
        lines = r.stdout.splitlines()
        assert len(lines) == 1
        snap = json.loads(lines[0])
        assert snap["swarm"] == sw.info.name and snap["r_c"] == sw.info.r_c
        assert [u["id"] for u in snap["uavs"]] == list(sw.info.uavs)
        truth = sw.truth.positions_at(time.time())
        for u in snap["uavs"]:
            assert u["phase"] == "ready" and u["armed"] and u["heard_s_ago"] < 2
            assert math.dist((u["x"], u["y"]), truth[u["id"]]) < 3.0
            assert abs(u["clock_offset_s"]) < 0.5, "measured and published (one host: ~0)"
        assert {(e["a"], e["b"]) for e in snap["edges"]} == set(sw.info.edges)
        assert all(e["band"] == "ok" and e["length_m"] < sw.info.r_c for e in snap["edges"])

        live = subprocess.Popen(
            [sys.executable, "-m", "tpmp", "gcs", "--swarm", swarm, "status", "--json",
             "--interval", "0.5"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert live.stdout is not None
        try:
            stamps = [json.loads(live.stdout.readline())["t"] for _ in range(3)]
        finally:
            live.terminate()
            live.wait(timeout=10)
        assert stamps == sorted(stamps) and stamps[-1] - stamps[0] >= 0.9

        r = tpmp("gcs", "--swarm", swarm, "status", "--once")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "…" not in r.stdout
        for u in snap["uavs"]:  # every row whole: id, phase, position to a tenth
            row = next(line for line in r.stdout.splitlines() if line.startswith(f"│ {u['id']} "))
            assert "ready" in row and "s ago" in row
            numbers = [float(v) for v in re.findall(r"-?\d+\.\d", row)]
            assert len(numbers) == 6  # position, destination (x, y each), heard and clock
            assert math.dist(numbers[:2], (u["x"], u["y"])) < 1.0
            assert re.search(r"│ (\d+:\d+ ?)+ +│", row)  # its edge lengths

        tables = subprocess.Popen(
            [sys.executable, "-m", "tpmp", "gcs", "--swarm", swarm, "status", "--interval", "0.5"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert tables.stdout is not None
        try:
            text = ""
            while text.count("└") < 2:  # two whole tables, one after the other
                text += tables.stdout.readline()
        finally:
            tables.terminate()
            tables.wait(timeout=10)
        assert "…" not in text and text.count("│ 0 ") == 2

        r = tpmp("gcs", "--swarm", swarm, "status", "--json", "--interval", "0")
        assert r.returncode == 2 and "--interval" in r.stderr

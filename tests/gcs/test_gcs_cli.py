"""`tpmp gcs` and `tpmp demo` as processes against real swarms on the mock autopilot."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.config import load
from experiments.scenario import Scenario, UavSpec
from gcs.local import LocalSwarm, agents_per_process
from gcs.session import Session, SwarmInfo
from tests.agent.swarm_proc import climb_fast
from tests.conditions import wait_until
from tests.planner.swarms import random_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(420)]


def tpmp(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tpmp", *args], capture_output=True, text=True, timeout=timeout
    )


def four_uavs() -> Scenario:
    topo, pos = random_swarm(4, 21, spread=0.8)
    uavs = tuple(UavSpec(u, round(pos[u][0], 2), round(pos[u][1], 2)) for u in topo.ids)
    return Scenario(50.0, 70.0, 8.0, uavs, topo.edges, ())


def test_gcs_commands_against_a_live_swarm(tmp_path: Path) -> None:
    sw = LocalSwarm(four_uavs(), tmp_path / "swarm", area_half_m=300.0)
    climb_fast(sw.files.sitl, "px4")  # the take-off is not the point
    with sw:
        swarm = str(sw.files.swarm)
        info = SwarmInfo.load(swarm)
        with Session(info, connect_timeout_s=30) as s:
            s.wait_for_swarm()
            deadline = time.time() + 90
            ready: set[int] = set()
            while len(ready) < 4 and time.time() < deadline:
                ready |= {
                    m.uav
                    for _, _, m, _ in s.drain(0.2)
                    if type(m).__name__ == "State" and m.phase == "ready"
                }
            assert len(ready) == 4, sw.log_tails()

        r = tpmp("gcs", "--swarm", swarm, "status", "--once")
        assert r.returncode == 0, r.stdout + r.stderr
        for u in info.uavs:
            assert f"│ {u} " in r.stdout
        assert "ready" in r.stdout

        r = tpmp("gcs", "--swarm", swarm, "target", "5000", "0")
        assert r.returncode == 1
        assert "refused" in r.stdout and "outside the operating area" in r.stdout

        rec = tmp_path / "rec.jsonl"
        recorder = subprocess.Popen(
            [sys.executable, "-m", "tpmp", "gcs", "--swarm", swarm, "record", str(rec)]
        )
        # recording: the file fills up (its first buffer flushed) once the recorder hears the swarm
        wait_until(lambda: rec.exists() and rec.stat().st_size > 0, 30, what="the recorder records")
        r = tpmp("gcs", "--swarm", swarm, "target", "60", "-60", "--timeout", "150", timeout=200)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "accepted: target" in r.stdout and "covered: target" in r.stdout
        assert "in view: target" in r.stdout, r.stdout

        r = tpmp("gcs", "--swarm", swarm, "routes")
        assert r.returncode == 0, r.stdout
        assert r.stdout.count("(UAV ") == 4 * 3  # every UAV has a route to the 3 others

        recorder.terminate()
        recorder.wait(timeout=10)
        lines = rec.read_text().splitlines()
        assert len(lines) > 100
        assert any(json.loads(line)["key"].endswith("/targets") for line in lines)
        assert any(json.loads(line)["key"].endswith("/in_view") for line in lines)
        png = tmp_path / "rec.png"
        r = tpmp("gcs", "--swarm", swarm, "plot", str(rec), "--out", str(png))
        assert r.returncode == 0, r.stderr
        assert png.stat().st_size > 10_000


def test_gcs_bad_input(tmp_path: Path) -> None:
    r = tpmp("gcs", "--swarm", str(tmp_path / "none.toml"), "status", "--once")
    assert r.returncode == 2 and "cannot read" in r.stderr
    cfg = Path("config/demo.toml").read_text().replace("tcp/127.0.0.1:745", "tcp/127.0.0.1:1745")
    (tmp_path / "ghost.toml").write_text(cfg)
    r = tpmp("gcs", "--swarm", str(tmp_path / "ghost.toml"), "status", "--once")
    assert r.returncode == 2 and "no agent of swarm 'demo' answers" in r.stderr
    (tmp_path / "bad.json").write_text("{nope")
    r = tpmp(
        "gcs", "--swarm", "config/demo.toml", "plot", str(tmp_path / "bad.json"), "--out", "x.png"
    )
    assert r.returncode == 2 and "not a recording line" in r.stderr


def first_in_view_and_covered(recording: Path) -> tuple[dict[int, float], dict[int, float]]:
    """Per target, when some UAV first reported it in view, and when it was reported covered."""
    from agent.messages import InView, TargetStatus
    from gcs.record import read

    seen: dict[int, float] = {}
    covered: dict[int, float] = {}
    for _, _, msg in read(recording):
        if isinstance(msg, InView):
            seen[msg.target_id] = min(msg.t, seen.get(msg.target_id, msg.t))
        elif isinstance(msg, TargetStatus) and msg.status == "covered":
            covered.setdefault(msg.target_id or 0, msg.t)
    return seen, covered


def test_demo_five_uavs_five_targets(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = tpmp("demo", "--uavs", "5", "--targets", "5", "--seed", "2", "--out", str(out), timeout=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["covered"] == 5 and summary["violations"] == 0
    assert summary["longest_edge_m"] <= 70.0 and summary["truth_rate_hz"] >= 10
    assert (out / "demo.png").stat().st_size > 10_000
    assert "demo done" in r.stdout
    # coverage as it happens (issue 15): every covered target was in view first
    seen, covered = first_in_view_and_covered(out / "recording.jsonl")
    assert len(covered) == 5 and set(covered) <= set(seen), (seen, covered)
    for tid, t in covered.items():
        assert seen[tid] <= t, f"target {tid} in view at {seen[tid]:.2f}, covered at {t:.2f}"
    assert summary["in_view"] == 5
    assert 0.0 <= summary["mean_in_view_time_s"] <= summary["mean_coverage_time_s"]
    assert "(in view; 5 targets seen)" in r.stdout
    # nothing left behind
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == ""


@pytest.mark.skipif(
    os.environ.get("TPMP_SCALE_TESTS") != "1",
    reason="25 full agents saturate a 2-core machine while they fly: 1 of 5 runs failed under "
    "the suite's load (docs/results.md, 'Cheaper moving agents'); TPMP_SCALE_TESTS=1 runs it",
)
def test_demo_25_uavs_hosted_10_targets(tmp_path: Path) -> None:
    """Issue 16's system test: 25 full agents on the mock, several per process (the demo's
    rule on 2 cores), through the router; ground truth at ≥ 10 Hz: all covered, no violation."""
    out = tmp_path / "demo"
    r = tpmp(
        "demo", "--uavs", "25", "--targets", "10", "--seed", "1", "--out", str(out),
        timeout=600,
    )  # fmt: skip
    error = [line for line in r.stdout.splitlines() if "tpmp demo: error" in line]
    assert r.returncode == 0, "\n".join(error) + r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["covered"] == 10 and summary["violations"] == 0, summary
    assert summary["longest_edge_m"] <= 70.0 and summary["truth_rate_hz"] >= 10
    assert summary["alarms"] == 0
    assert "demo done" in r.stdout
    pp = agents_per_process(25)
    if pp > 1:  # (a machine with more cores runs a process per agent)
        assert f"{pp} agents per process" in r.stdout, r.stdout[:3000]
    assert "Zenoh clients of one router process" in r.stdout
    seen, covered = first_in_view_and_covered(out / "recording.jsonl")
    assert len(covered) == 10 and set(covered) <= set(seen), (seen, covered)
    # nothing left behind
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == ""


@pytest.mark.parametrize(
    ("blend", "zenoh"), [(False, "router"), (True, "peer")], ids=["braking-router", "blending-mesh"]
)
def test_demo_with_an_agent_killed_mid_run(tmp_path: Path, blend: bool, zenoh: str) -> None:
    """Blending: the kill lands in a blend's window (issue 15), and everyone halts along it.
    Braking, through ``tpmp router`` (issue 16): full agents, the mock and the ground station
    as its clients; the killed agent's neighbours learn it through the router."""
    out = tmp_path / "demo"
    r = tpmp(
        "demo", "--uavs", "6", "--targets", "6", "--seed", "3", "--out", str(out),
        "--kill", "2", "--kill-at", "8", "--zenoh", zenoh, *([] if blend else ["--brake"]),
        timeout=400,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["covered"] == 6 and summary["violations"] == 0, summary
    assert summary["killed_uav"] == 2 and 0 < summary["recovered_after_s"] < 60
    assert not blend or summary["blended_transitions"] > 0
    swarm = load(out / "swarm" / "swarm.toml")
    if zenoh == "router":
        assert "Zenoh clients of one router process" in r.stdout
        assert swarm.zenoh.mode == "client" and len(swarm.zenoh.connect) == 1
        assert "router for swarm 'demo'" in (out / "swarm" / "router.log").read_text()
    else:
        assert swarm.zenoh.mode == "peer"
    assert "UAV 2 killed; the topology recovered" in r.stdout

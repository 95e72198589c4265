"""Issue 12's hostile inputs against real agent processes on the mock, with ground truth.

Each test starts ``tpmp sitl`` and five ``tpmp agent`` processes, lets them
form up, then a plain ``zenoh.open()`` session connected to the agents'
endpoints (multicast off, like any peer on the swarm's network) puts forged
messages on the swarm's keys. Afterwards every agent process must still be
alive, the swarm must still cover a legitimate target, and the mock's
observer (ground truth, never the agents' word) must show no Ẽ edge over
``r_c`` and nobody outside the operating area. The swarm is an open one
(``insecure = true``, no access control), so the forger may put under any
key: it speaks as the coordinator (``uav/0/…``), the strongest forgery there.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from shapely.geometry import Point as ShapelyPoint
from shapely.geometry import Polygon

from agent.messages import Alarm, Decision, State, SubmitReply, TargetStatus, decode, encode
from tests.agent.swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(420)]

AREA_HALF_M = 500.0
"""The issue's demo area: (650, 0) lies outside it."""


def forger(sw: Swarm) -> zenoh.Session:
    """A plain Zenoh peer on the swarm's network: no tpmp code between it and the wire."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("connect/endpoints", json.dumps(list(sw.info.endpoints)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[Swarm]:
    with Swarm(small_swarm(5, 7), tmp_path, area_half_m=AREA_HALF_M) as sw:
        sw.wait(sw.ready, 120, "every agent in formation")
        yield sw


def keep_putting(sw: Swarm, z: zenoh.Session, key: str, payload: bytes, seconds: float) -> None:
    """Put ``payload`` at 5 Hz (a peer's state rate) for ``seconds``, listening meanwhile.

    Checks nobody died after each put. (A 20 Hz flood of refused messages,
    each logged and reported by five agents, starved the agents' setpoint
    streams on a loaded two-core machine: that is a flood, not this test.)
    """
    deadline = time.time() + seconds
    while time.time() < deadline:
        z.put(key, payload)
        sw.pump(0.2)
        dead = set(sw.dead_agents()) - sw.exits_ok
        assert not dead, f"agents {sorted(dead)} exited\n{sw.log_tails()}"


def positions(sw: Swarm) -> list[tuple[int, float, float]]:
    """Every member's latest reported position."""
    latest = {m.uav: m for m in sw.received if isinstance(m, State)}
    return [(u, latest[u].x, latest[u].y) for u in sorted(sw.cfg.topology.ids)]


def assert_still_flying_safely(sw: Swarm, x: float, y: float) -> None:
    """All agents alive; a real target is still covered; ground truth keeps r_c and the area."""
    reply = sw.submit(x, y)
    assert reply.accepted, reply
    tid = reply.target_id
    sw.wait(lambda: tid in sw.statuses("covered"), 180, f"target {tid} covered")
    assert all(p.poll() is None for p in sw.agents.values()), sw.log_tails()
    longest, when = sw.longest_live_edge()
    assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth at {when}"
    area = Polygon(sw.cfg.area).buffer(5.0)  # GPS and tracking error
    outside = [(u, x, y) for _, u, x, y in sw.truth.samples if not area.covers(ShapelyPoint(x, y))]
    assert not outside, f"flown outside the area: {outside[:3]}"


def test_live_latitude_1e308_is_refused_by_the_cli_and_by_the_coordinator(swarm: Swarm) -> None:
    """Row 1: `gcs target --lat 1e308 --lon 0` killed all five agents (ValueError in _refuse)."""
    sw = swarm
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tpmp",
            "gcs",
            "--swarm",
            str(sw.files.swarm),
            "target",
            "--lat",
            "1e308",
            "--lon",
            "0",
            "--no-wait",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--lat 1e+308 is not a latitude" in r.stderr
    # the raw submission, as the ground station's retries would send it, straight to the coordinator
    z = forger(sw)
    try:
        answers = []
        for _ in range(5):
            for reply in z.get(
                sw.gcs.keys.submit("forger"),
                payload=b'{"type":"submit","lat":1e308,"lon":0}',
                timeout=3.0,
            ):
                if reply.ok is not None:
                    answers.append(decode(reply.ok.payload.to_bytes()))
            sw.pump(0.2)
    finally:
        z.close()
    assert answers, "the coordinator answered"
    for a in answers:
        assert isinstance(a, SubmitReply) and not a.accepted
        assert "TargetSubmit.lat: 1e+308 is not a latitude" in a.reason
    assert_still_flying_safely(sw, 180.0, -150.0)


def test_live_state_at_1_7e308_needs_bounds_on_receipt(swarm: Swarm) -> None:
    """Row 3: a UAV state at (1.7e308, 1.7e308) made its neighbour exit (Alarm(length=inf)).

    The node checks every received message against the swarm's bounds
    (``agent.messages.Bounds.check``, called in ``Node._handle``) before the
    protocol sees it: the state is refused on receipt, so neither the safety
    monitor nor a recovery (which once overflowed in
    ``planner.management.recover`` from a "last position" at 1.7e308) ever
    uses it.
    """
    sw = swarm
    victim = 4
    forged = encode(State(uav=victim, t=time.time() + 5.0, phase="ready", x=1.7e308, y=1.7e308))
    z = forger(sw)
    try:
        keep_putting(sw, z, sw.gcs.keys.state(victim), forged, 4.0)
    finally:
        z.close()
    assert_still_flying_safely(sw, -160.0, 120.0)


def test_live_decision_to_1e308_needs_bounds_on_receipt(swarm: Swarm) -> None:
    """Row 4: a decision with destinations at 1e308 killed every setpoint thread.

    The node's bounds check (``agent.messages.Bounds.check``) refuses the
    decision on receipt; the setpoint thread never sees a destination it
    cannot encode.
    """
    sw = swarm
    sw.pump(0.5)
    now = time.time()
    starts = positions(sw)
    forged = Decision(
        r=10_000,
        outcome="committed",
        target_id=1,
        t_dep=now + 1.0,
        t_move=10.0,
        starts=starts,
        dests=[(u, 1e308, 1e308) for u, _, _ in starts],
    )
    z = forger(sw)
    try:
        keep_putting(sw, z, sw.gcs.keys.plan(0), encode(forged), 2.0)
    finally:
        z.close()
    sw.pump(3.0)
    assert_still_flying_safely(sw, 150.0, 160.0)


def test_live_accepted_target_outside_the_area_needs_bounds_on_receipt(swarm: Swarm) -> None:
    """Row 7: a target status `accepted` at (650, 0), outside the area, was planned and flown.

    The node's bounds check (``agent.messages.Bounds.check``) refuses the
    status on receipt, and the protocol plans an ``accepted`` target only if
    it passes a submission's checks (``Targets.on_target_status``).
    """
    sw = swarm
    forged = TargetStatus(target_id=9001, status="accepted", t=time.time(), x=650.0, y=0.0)
    z = forger(sw)
    try:
        keep_putting(sw, z, sw.gcs.keys.targets(0), encode(forged), 1.0)
    finally:
        z.close()
    assert_still_flying_safely(sw, 200.0, 0.0)
    planned = [m for m in sw.received if isinstance(m, Decision) and m.target_id == 9001]
    assert not planned, f"the forged target was planned: {planned[0]}"
    assert 9001 not in sw.statuses("covered")


def test_live_decision_flying_neighbours_apart_stops_within_r_c(swarm: Swarm) -> None:
    """Row 6: a decision flying neighbours apart: alarms at 69 m, ground truth reached 80.1 m.

    Each agent checks a decision before flying it (``agent.protocol.decisions``:
    every edge within r_c - margin at the destination) and refuses this one;
    had one flown, the safety monitor predicts each edge over the braking
    distance from the reported velocities and ``a_max``. No edge passes r_c.
    """
    sw = swarm
    sw.pump(0.5)
    starts = positions(sw)
    at = {u: (x, y) for u, x, y in starts}
    a, b = max(sw.cfg.topology.edges, key=lambda e: math.dist(at[e[0]], at[e[1]]))
    ux, uy = ((at[b][0] - at[a][0]) / math.dist(at[a], at[b]),
              (at[b][1] - at[a][1]) / math.dist(at[a], at[b]))  # fmt: skip
    leg_m = 60.0
    dests = dict(at)
    dests[a] = (at[a][0] - ux * leg_m, at[a][1] - uy * leg_m)
    dests[b] = (at[b][0] + ux * leg_m, at[b][1] + uy * leg_m)
    forged = Decision(
        r=10_000, outcome="committed", target_id=1, t_dep=time.time() + 1.0,
        t_move=leg_m / sw.cfg.v_max, starts=starts,
        dests=[(u, *dests[u]) for u, _, _ in starts],
    )  # fmt: skip
    z = forger(sw)
    try:
        keep_putting(sw, z, sw.gcs.keys.plan(0), encode(forged), 1.5)
    finally:
        z.close()
    deadline = time.time() + leg_m / sw.cfg.v_max + 15.0  # the leg, braking and settling
    while time.time() < deadline:
        sw.pump(0.2)
    assert all(p.poll() is None for p in sw.agents.values()), sw.log_tails()
    longest, when = sw.longest_live_edge()
    alarms = [m for m in sw.received if isinstance(m, Alarm) and m.kind == "edge"]
    first = min(alarms, key=lambda m: m.t, default=None)
    seen = (
        f"first alarm {when - first.t:.2f} s before, at {first.length:.2f} m (UAV {first.uav})"
        if first is not None
        else "no edge alarm"
    )
    print(f"longest edge in ground truth: {longest:.2f} m (r_c = {sw.cfg.r_c:g} m); {seen}")
    assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth; {seen}"

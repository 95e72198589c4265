"""Issue 12's rows about processes, against real agent processes on the mock, with ground truth.

One small swarm (``tpmp sitl`` and five ``tpmp agent`` processes, a random
tree) flies the three rows in turn, since each swarm costs CI its start-up:

- ``gcs command rtl --uav 4`` and ``land --uav 3`` (both leaves of the tree):
  each is a leave, Alg. 5 runs, the coordinator is ready again and the next
  target is covered (before: the UAV was neither a member nor gone, and the
  coordinator was never ready again);
- the landed UAV 3's agent started again without ``--join``: it refuses
  ("use --join", exit status 2), its vehicle stays on the ground and the
  swarm is not disturbed (before: it flew to its configured spot, claimed to
  coordinate, raised an alarm and hovered, removed, for good);
- ``tpmp sitl`` killed mid-plan: the agents exit, and the target they were
  flying for gets its final status (``given_up``), heard by the ground
  station (before: the agents exited with it still ``accepted``).

Each test runs alone too (``-k``): it does what an earlier one would have
done first. Ground truth is the mock's observer stream, never the agents'.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from agent.messages import Alarm, Decision, Event, Leaving, State
from tests.agent.swarm_proc import Swarm, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow]

RTL_UAV = 4
"""A leaf of ``small_swarm(5, 7)`` (edges 0-1, 1-2, 1-4, 2-3), not the coordinator."""
LAND_UAV = 3
"""The other leaf; after both leave, 0-1-2 flies on."""
FINAL = ("covered", "given_up", "refused")
"""A target's final statuses."""


@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Swarm]:
    """Five UAVs in formation, for the whole module; RTL and landing quick (test parameters)."""
    tmp = tmp_path_factory.mktemp("live_rows")
    with Swarm(small_swarm(5, 7), tmp, area_half_m=500.0, fast_descent=True) as sw:
        sw.wait(sw.ready, 120, "every agent in formation")
        yield sw


def gcs(sw: Swarm, *args: str) -> subprocess.CompletedProcess[str]:
    """``tpmp gcs`` as an operator types it."""
    return subprocess.run(
        [sys.executable, "-m", "tpmp", "gcs", "--swarm", str(sw.files.swarm), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def latest_states(sw: Swarm) -> dict[int, State]:
    """Each UAV's latest state heard."""
    return {m.uav: m for m in sw.received if isinstance(m, State)}


def members(sw: Swarm) -> list[int]:
    """The members of the latest topology decision heard (the configured Ẽ before any)."""
    changes = sw.changes()
    return sorted(changes[-1].members) if changes else sorted(sw.cfg.topology.ids)


def all_ready(sw: Swarm, version: int) -> bool:
    """Every member of the latest topology reports ``ready`` at ``version``."""
    st = latest_states(sw)
    return all(u in st and st[u].phase == "ready" and st[u].version == version for u in members(sw))


def cover(sw: Swarm, x: float, y: float, timeout_s: float = 150.0) -> int:
    """Submit a target and wait until it is covered; its id."""
    reply = sw.submit(x, y)
    assert reply.accepted, reply
    tid: int = reply.target_id
    sw.wait(lambda: tid in sw.statuses("covered"), timeout_s, f"target {tid} covered")
    return tid


def assert_edges_kept(sw: Swarm) -> None:
    """No Ẽ edge in force (UAVs the test took out excepted) over r_c in ground truth."""
    longest, when = sw.longest_live_edge()
    assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth at {when:.2f}"


def last_seen(sw: Swarm, uav: int, since: float = -math.inf) -> list[tuple[float, float, float]]:
    """``(t, x, y)`` of ``uav`` in ground truth from ``since``."""
    return [(t, x, y) for t, u, x, y in list(sw.truth.samples) if u == uav and t >= since]


def leave_by_command(sw: Swarm, uav: int, cmd: str) -> Decision:
    """``gcs command <cmd> --uav <uav>``, then the recovery without it; that topology decision.

    Idempotent, so that each test can start from here.
    """
    if uav not in sw.out:
        before = sw.changes()[-1].version if sw.changes() else 0
        sw.out[uav] = time.time()  # the operator's choice: its edges are no longer the swarm's
        sw.exits_ok.add(uav)  # once landed, its agent ends
        r = gcs(sw, "command", cmd, "--uav", str(uav))
        assert r.returncode == 0, r.stdout + r.stderr

        def recovered() -> bool:
            d = sw.changes()[-1] if sw.changes() else None
            return d is not None and d.version > before and uav not in d.members

        sw.wait(recovered, 60, f"the recovery without UAV {uav} ({cmd})")
    return next(d for d in sw.changes() if uav not in d.members)


def landed(sw: Swarm, uav: int) -> None:
    """Wait for ``uav``'s agent to end: a departed agent stops once its vehicle has disarmed."""
    sw.wait(lambda: sw.agents[uav].poll() is not None, 90, f"UAV {uav} landed, its agent ended")


def test_rtl_or_land_of_one_uav_is_a_leave_and_the_swarm_plans_on(swarm: Swarm) -> None:
    """Row 11: the UAV commanded home or down alone leaves (Alg. 5); the swarm covers targets.

    The swarm stands at its launch spots here, so the return to launch comes
    straight down too: what is tested is the swarm's side, not the autopilot's.
    """
    sw = swarm
    t_cmd = {}
    for uav, cmd in ((RTL_UAV, "rtl"), (LAND_UAV, "land")):
        t_cmd[uav] = time.time()
        d = leave_by_command(sw, uav, cmd)
        assert f"UAV {uav}" in d.change and d.t_switch > t_cmd[uav] - 1.0, d
    version = sw.changes()[-1].version
    sw.wait(lambda: all_ready(sw, version), 30, f"every member ready at version {version}")
    assert members(sw) == [0, 1, 2]
    cover(sw, -120.0, 90.0)
    for uav in (RTL_UAV, LAND_UAV):
        note = next((m for m in sw.received if isinstance(m, Leaving) and m.uav == uav), None)
        assert note is not None, f"UAV {uav} announced no leave"
        landed(sw, uav)
        assert sw.agents[uav].returncode == 3, sw.log_tails()  # departed (not home), disarmed
        track = last_seen(sw, uav, t_cmd[uav])  # ground truth: it came down where it stood
        assert track, f"no ground truth for UAV {uav}"
        start, end = track[0][1:], track[-1][1:]
        assert math.dist(start, end) < 3.0, f"UAV {uav} came down at {end}, not at {start}"
    assert sorted(sw.dead_agents()) == [LAND_UAV, RTL_UAV], sw.log_tails()
    assert_edges_kept(sw)


def committed(sw: Swarm, tid: int) -> Decision | None:
    """The committed decision heard for target ``tid``, if any."""
    return next(
        (
            m
            for m in sw.received
            if isinstance(m, Decision) and m.target_id == tid and m.outcome == "committed"
        ),
        None,
    )


def under_way(sw: Swarm, tid: int) -> bool:
    """Target ``tid``'s plan is being flown (2 s past its departure)."""
    d = committed(sw, tid)
    return d is not None and time.time() > d.t_dep + 2.0


def test_an_agent_restarted_without_join_is_refused_and_the_swarm_flies_on(swarm: Swarm) -> None:
    """Row 14: the restarted agent exits with status 2, "use --join"; the swarm plans and flies.

    The swarm's plan for a new target is flown meanwhile; the next test kills the mock in it.
    """
    sw = swarm
    leave_by_command(sw, LAND_UAV, "land")
    landed(sw, LAND_UAV)
    version = sw.changes()[-1].version
    sw.wait(lambda: all_ready(sw, version), 30, f"every member ready at version {version}")
    t0 = time.time()
    where = last_seen(sw, LAND_UAV, t0 - 2.0)[-1][1:]
    reply = sw.submit(220.0, 200.0)  # a long leg: still flown when the next test starts
    assert reply.accepted, reply
    args = ["agent", "--config", str(sw.files.swarm), "--id", str(LAND_UAV)]
    again = sw._spawn(f"agent{LAND_UAV}-again", *args)  # its own log: the first one stays
    try:
        sw.wait(lambda: again.poll() is not None, 60, f"the restarted agent {LAND_UAV} refusing")
    finally:
        if again.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(again.pid, signal.SIGKILL)
    log = sw.logs[-1].read_text(errors="replace")
    assert again.returncode == 2, log[-3000:]
    assert "use --join" in log, log[-3000:]
    said = [e for e in sw.events("duplicate_id") if e.uav == LAND_UAV and e.t >= t0]
    assert said and "use --join" in said[0].text, "the refusal was not published"
    sw.wait(lambda: under_way(sw, reply.target_id), 60, f"target {reply.target_id}'s plan flown")
    # its vehicle stayed on the ground, where it landed
    moved = [(t, x, y) for t, x, y in last_seen(sw, LAND_UAV, t0) if math.dist((x, y), where) > 1.0]
    assert not moved, f"UAV {LAND_UAV} moved after the restart: {moved[:3]}"
    # the swarm took no notice: no hold, no alarm, no change; nobody flies for UAV 3
    disturbed = [
        m
        for m in sw.received
        if (isinstance(m, Event) and m.t >= t0 and m.code in ("hold", "member_back"))
        or (isinstance(m, Alarm) and m.t >= t0)
    ]
    assert not disturbed, disturbed
    assert sw.changes()[-1].version == version
    d = committed(sw, reply.target_id)
    assert d is not None and LAND_UAV not in {u for u, *_ in d.dests}, d
    assert not [m for m in sw.received if isinstance(m, State) and m.uav == LAND_UAV and m.t >= t0
                and m.phase not in ("starting", "standby", "left")]  # fmt: skip
    assert_edges_kept(sw)


def test_the_mock_killed_mid_plan_every_accepted_target_gets_a_final_status(
    swarm: Swarm,
) -> None:
    """Row 15 (ends the swarm): the agents exit and the flown target is ``given_up``."""
    sw = swarm
    sw.pump()
    covered = sw.statuses("covered")
    flown = [
        t
        for t in sw.statuses("accepted")
        if t not in covered
        and (d := committed(sw, t)) is not None
        and d.t_dep + d.t_move > time.time() + 5.0
    ]
    if flown:  # the previous test's plan, still flown
        tid = flown[-1]
    else:
        reply = sw.submit(220.0, 200.0)
        assert reply.accepted, reply
        tid = reply.target_id
    sw.wait(lambda: under_way(sw, tid), 60, f"target {tid}'s plan under way")
    assert tid not in sw.statuses("covered")
    assert_edges_kept(sw)  # up to the kill: afterwards there is no ground truth
    flying = [u for u, p in sw.agents.items() if p.poll() is None]
    sw.exits_ok.update(flying)
    assert sw.mock is not None
    t_kill = time.time()
    os.killpg(sw.mock.pid, signal.SIGKILL)
    sw.mock.wait()

    def ended() -> bool:
        return all(sw.agents[u].poll() is not None for u in flying) and tid in sw.statuses(
            "given_up"
        )

    sw.wait(ended, 60, f"every agent gone and target {tid} given up")
    sw.pump(0.5)  # anything still on its way
    accepted = set(sw.statuses("accepted"))
    final = {t for s in FINAL for t in sw.statuses(s)}
    assert accepted <= final, f"accepted, never ended: {sorted(accepted - final)}"
    given_up = sw.statuses("given_up")[tid]
    print(
        f"\nmock killed {t_kill:.2f}: target {tid} given up after {given_up.t - t_kill:.1f} s "
        f"({given_up.reason}); agents' exit statuses "
        + ", ".join(f"{u}: {sw.agents[u].returncode}" for u in flying)
    )

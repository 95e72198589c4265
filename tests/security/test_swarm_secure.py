"""Real agent processes on the mock, with mutual TLS and access control on every link.

The ground station (its own certificate) holds and resumes the swarm; a
legitimate UAV certificate used by an attacker to command the swarm, to speak
for another UAV or to publish a coordinator's decision changes nothing; a
replayed hold is refused. Assertions are on the agents' side: their published
states and events, and ground truth from the mock.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.messages import Command, Decision, Event, State, encode
from agent.pki import init_keys
from tests.agent.swarm_proc import Swarm, small_swarm

from .helpers import raw_session

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(300)]


def _phases(sw: Swarm, since: float) -> dict[int, str]:
    """Each member's latest phase in states heard after ``since``."""
    out: dict[int, str] = {}
    for m, t in zip(sw.received, sw.received_at, strict=True):
        if isinstance(m, State) and t >= since:
            out[m.uav] = m.phase
    return out


def test_secured_swarm_obeys_its_ground_station_only(tmp_path: Path) -> None:
    scenario = small_swarm(3, 5)
    name = "secure3"
    keys = tmp_path / "keys"
    init_keys(keys, name, [(u.id, ["127.0.0.1"]) for u in scenario.uavs], ["ops"])
    with Swarm(scenario, tmp_path, name=name, keys=keys) as sw:
        assert sw.cfg.zenoh.keys == str(keys) and not sw.cfg.zenoh.insecure
        members = set(sw.cfg.topology.ids)
        sw.wait(sw.ready, 120, "every agent in formation")

        # A ground station with a valid certificate holds and resumes the swarm.
        t0 = time.time()
        hold = sw.gcs.stamp(Command(cmd="hold"))
        for _ in range(3):
            sw.gcs.command(hold)
        sw.wait(
            lambda: set(_phases(sw, t0).values()) == {"hold"} and set(_phases(sw, t0)) == members,
            30,
            "every agent holds",
        )
        t1 = time.time()
        sw.gcs.command(Command(cmd="resume"))
        sw.wait(
            lambda: set(_phases(sw, t1).values()) == {"ready"} and set(_phases(sw, t1)) == members,
            30,
            "every agent resumes",
        )

        # UAV 0's certificate in an attacker's hands: commands, forged states and decisions.
        victim = max(members)
        evil = raw_session(
            [u.zenoh_listen for u in sw.cfg.uavs],
            ca=keys / "ca.pem",
            cert=keys / "uav-0.pem",
            key=keys / "uav-0.key",
        )
        try:
            t2 = time.time()
            k = sw.gcs.keys
            for i in range(10):
                now = time.time()
                evil.put(k.command("ops"), encode(Command(cmd="hold", t=now, nonce=f"e{i}")))
                evil.put(k.plan(0), encode(Command(cmd="land", t=now, nonce=f"f{i}")))
                evil.put(
                    k.state(victim),
                    encode(State(uav=victim, t=now, phase="ready", x=3000.0, y=3000.0)),
                )
                evil.put(
                    k.plan(victim),
                    encode(Decision(r=900 + i, outcome="aborted", target_id=1, reason="forged")),
                )
                evil.put(
                    k.state(0), encode(State(uav=victim, t=now, phase="ready", x=3000.0, y=3000.0))
                )
                # The same hold the ground station sent: replayed, under its key, from a UAV.
                evil.put(k.command("ops"), encode(hold))
                # ... and by the ground station itself: a duplicate, taken once already.
                sw.gcs.z.put(k.command("ops"), encode(hold))
                time.sleep(0.2)
            # A refusal per message kind reached the ground station: the forgeries were seen.
            sw.wait(
                lambda: any("names UAV" in e.text for e in sw.events("refused")),
                20,
                "the bus refusing a state naming another UAV",
            )
            sw.wait(
                lambda: any("does not belong" in e.text for e in sw.events("refused")),
                20,
                "the bus refusing a command on a plan key",
            )
            for _ in range(15):
                sw.pump(0.1)
            phases = _phases(sw, t2 + 1.0)
            assert set(phases) == members and set(phases.values()) == {"ready"}, phases
            forged = [m for m in sw.received if isinstance(m, Decision) and m.reason == "forged"]
            assert not forged, "the ground station's session took a forged decision"
            assert not [
                e
                for e, t in zip(sw.received, sw.received_at, strict=True)
                if isinstance(e, Event) and e.code == "hold" and t > t2
            ]
        finally:
            evil.close()
        assert all(p.poll() is None for p in sw.agents.values())
        longest = max(length for _, length in sw.truth.edge_lengths())
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth"
        # Ground truth: nobody flew off to the forged 3 km position.
        final = sw.truth.positions_at(time.time())
        assert all(abs(x) < 500 and abs(y) < 500 for x, y in final.values()), final

        # The ground station's CLI on the secured swarm, as on an open one.
        gcs = [sys.executable, "-m", "tpmp", "gcs", "--swarm", str(sw.files.swarm)]
        bad = subprocess.run(
            [*gcs, "--identity", "nobody", "status", "--once"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert bad.returncode == 2 and "gcs-nobody.pem: no cert" in bad.stderr, bad.stderr
        t3 = time.time()
        cli = subprocess.run(
            [*gcs, "--identity", "ops", "command", "hold"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert cli.returncode == 0, cli.stderr
        sw.wait(
            lambda: set(_phases(sw, t3).values()) == {"hold"} and set(_phases(sw, t3)) == members,
            30,
            "every agent holds on the CLI's command",
        )
        status = subprocess.run(
            [*gcs, "status", "--once"], capture_output=True, text=True, timeout=60
        )
        assert status.returncode == 0, status.stderr
        assert status.stdout.count("hold") >= len(members), status.stdout

"""Real agent processes on the mock, with mutual TLS and access control on every link.

The ground station (its own certificate) holds and resumes the swarm. Every
attack of issue 14 — hold, resume, land and rtl the swarm, a committed plan 2 km
out of its area, a forged ``leaving`` for a healthy UAV, forged positions, an
injected target (a submission and a ``target`` status) — comes from three kinds
of attacker: a stranger (plain TCP to the TLS endpoints, or TLS without a
certificate), an impostor with a certificate of another swarm's CA, and a
legitimate UAV's certificate used for other UAVs' keys and for the
coordinator's role. None changes anything: assertions are on the agents' side
(their states and events, their logs) and on ground truth from the mock. A
replayed hold is refused.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from agent.keys import Keys
from agent.messages import (
    BOUNDS_MARGIN_M,
    Command,
    Decision,
    Event,
    Leaving,
    State,
    TargetStatus,
    TargetSubmit,
    encode,
)
from agent.pki import init_keys
from tests.agent.swarm_proc import Swarm, small_swarm

from .helpers import raw_session

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(300)]

FORGED = "forged"
"""The ``reason`` of every forged decision and target status: told apart in what was heard."""
FAR_M = 2000.0
"""How far out of its area the forged plans and positions put the formation."""
TARGET = 777
"""The forged target's id."""
HANDSHAKE_REFUSALS = {
    "plain TCP": "received corrupt message",
    "TLS, no certificate": "peer sent no certificates",
    "another CA's certificate": "invalid peer certificate",
    "another CA, trusting it only": "received fatal alert",
}
"""What Zenoh 1.10.2 logs (``warn``, ``zenoh_link_tls::unicast``) when it refuses each stranger."""


def _phases(sw: Swarm, since: float) -> dict[int, str]:
    """Each member's latest phase in states heard after ``since``."""
    out: dict[int, str] = {}
    for m, t in zip(sw.received, sw.received_at, strict=True):
        if isinstance(m, State) and t >= since:
            out[m.uav] = m.phase
    return out


def _latest_states(sw: Swarm) -> dict[int, State]:
    out: dict[int, State] = {}
    for m in sw.received:
        if isinstance(m, State):
            out[m.uav] = m
    return out


def _forgeries(
    k: Keys,
    attacker: int,
    victim: int,
    coordinator: int,
    states: dict[int, State],
    edges: list[tuple[int, int]],
    out_x: float,
    tag: str,
) -> list[tuple[str, bytes]]:
    """Every Zenoh attack of issue 14 on the swarm of ``states``: ``(key, payload)`` pairs.

    Each forged thing goes on the key whose owner it pretends to be, and on the
    attacker's own key (where only a legitimate UAV's certificate gets it past
    Zenoh's access control, for the protocol to refuse).
    """
    now = time.time()
    version = max(s.version for s in states.values())
    epoch = max(s.epoch for s in states.values())
    starts = [(u, s.x, s.y) for u, s in sorted(states.items())]
    # 2 km out (past what any message may name), and out of the area by less (a plausible plan).
    far = [(u, x + FAR_M, y + FAR_M) for u, x, y in starts]
    out_of_area = [(u, out_x, y) for u, _, y in starts]
    # And a plan a coordinator could have made: the formation 300 m on, inside the area, at
    # v_max at most. Only the protocol's check of who sent it stands in its way.
    inside = [(u, x + 300.0, y + 300.0) for u, x, y in starts]
    out: list[tuple[str, bytes]] = []
    for c in ("hold", "land", "rtl"):
        cmd = Command(cmd=c, t=now, nonce=f"{tag}-{c}-{now:.6f}")  # type: ignore[arg-type]
        out.append((k.command("ops"), encode(cmd)))
    # As the coordinator of this topology, and of a next one.
    for v, dests in (
        (version, far),
        (version, out_of_area),
        (version, inside),
        (version + 1, inside),
    ):
        plan = Decision(
            r=epoch + 1,
            outcome="committed",
            target_id=TARGET,
            t_dep=now + 1.0,
            t_move=90.0,
            starts=starts,
            dests=dests,
            reason=FORGED,
            version=v,
            members=sorted(states) if v > 0 else [],
            edges=list(edges) if v > 0 else [],
        )
        out += [(k.plan(coordinator), encode(plan)), (k.plan(attacker), encode(plan))]
    s = states[victim]
    leaving = Leaving(t=now, uav=victim, x=s.x, y=s.y, reason="disarmed")
    out += [(k.plan(victim), encode(leaving)), (k.plan(attacker), encode(leaving))]
    lie = State(uav=victim, t=now, phase="ready", x=s.x + FAR_M, y=s.y, version=version)
    for key in (k.state(victim), k.summary(victim), k.state(attacker), k.summary(attacker)):
        out.append((key, encode(lie)))
    status = TargetStatus(
        target_id=TARGET, status="accepted", t=now, x=s.x + 5.0, y=s.y, reason=FORGED
    )
    out += [(k.targets(coordinator), encode(status)), (k.targets(attacker), encode(status))]
    return out


def _attack(
    sessions: dict[str, zenoh.Session], puts: list[tuple[str, bytes]], k: Keys, *, submit: bool
) -> list[str]:
    """Put ``puts`` from every session (and with ``submit``, submit a target); who got an answer."""
    answered = []
    for name, s in sessions.items():
        for key, payload in puts:
            s.put(key, payload)
        if submit:
            sub = encode(TargetSubmit(target_id=TARGET + 1, x=1.0, y=1.0, source=FORGED))
            replies = s.get(k.submit("ops"), payload=sub, timeout=0.3)
            if any(r.ok is not None for r in replies):
                answered.append(name)
    return answered


def test_secured_swarm_obeys_its_ground_station_only(tmp_path: Path) -> None:
    scenario = small_swarm(3, 5)
    name = "secure3"
    keys = tmp_path / "keys"
    init_keys(keys, name, [(u.id, ["127.0.0.1"]) for u in scenario.uavs], ["ops"])
    # Another swarm's CA: the same swarm name and common names, so only the CA differs.
    other = tmp_path / "other"
    init_keys(other, name, [(u.id, ["127.0.0.1"]) for u in scenario.uavs], ["ops"])
    with Swarm(scenario, tmp_path, name=name, keys=keys) as sw:
        assert sw.cfg.zenoh.keys == str(keys) and not sw.cfg.zenoh.insecure
        members = set(sw.cfg.topology.ids)
        k = sw.gcs.keys
        endpoints = [u.zenoh_listen for u in sw.cfg.uavs]
        sw.wait(sw.ready, 120, "every agent in formation")
        sw.wait(lambda: any(s.coordinator for s in _latest_states(sw).values()), 30, "coordinator")
        states = _latest_states(sw)
        edges = list(sw.cfg.topology.edges)
        out_x = max(x for x, _ in sw.cfg.area) + BOUNDS_MARGIN_M / 2  # outside the area
        coordinator = next(u for u, s in states.items() if s.coordinator)
        attacker = min(members - {coordinator})  # a member that is not the coordinator
        victim = max(members - {attacker})

        strangers = {
            "plain TCP": raw_session([e.replace("tls/", "tcp/") for e in endpoints]),
            "TLS, no certificate": raw_session(endpoints, ca=keys / "ca.pem"),
            "another CA's certificate": raw_session(
                endpoints, ca=keys / "ca.pem", cert=other / "gcs-ops.pem", key=other / "gcs-ops.key"
            ),
            "another CA, trusting it only": raw_session(
                endpoints,
                ca=other / "ca.pem",
                cert=other / f"uav-{attacker}.pem",
                key=other / f"uav-{attacker}.key",
            ),
        }
        # A legitimate UAV's certificate in an attacker's hands: a session without our rules.
        evil = raw_session(
            endpoints,
            ca=keys / "ca.pem",
            cert=keys / f"uav-{attacker}.pem",
            key=keys / f"uav-{attacker}.key",
        )
        everyone = {**strangers, f"UAV {attacker}'s certificate": evil}
        try:
            # The ground station holds the swarm; nobody else resumes it.
            t0 = time.time()
            hold = sw.gcs.stamp(Command(cmd="hold"))
            for _ in range(3):
                sw.gcs.command(hold)
            sw.wait(
                lambda: (
                    set(_phases(sw, t0).values()) == {"hold"} and set(_phases(sw, t0)) == members
                ),
                30,
                "every agent holds",
            )
            for i in range(5):
                now = time.time()
                resume = encode(Command(cmd="resume", t=now, nonce=f"resume{i}"))
                _attack(everyone, [(k.command("ops"), resume)], k, submit=False)
                sw.pump(0.2)
            for _ in range(10):
                sw.pump(0.1)
            phases = _phases(sw, time.time() - 2.0)
            assert set(phases) == members and set(phases.values()) == {"hold"}, phases
            t1 = time.time()
            sw.gcs.command(Command(cmd="resume"))
            sw.wait(
                lambda: (
                    set(_phases(sw, t1).values()) == {"ready"} and set(_phases(sw, t1)) == members
                ),
                30,
                "every agent resumes",
            )

            # Every attack, from everyone, ten times over.
            t2 = time.time()
            before = sw.truth.positions_at(t2)
            states = _latest_states(sw)
            for i in range(10):
                puts = _forgeries(k, attacker, victim, coordinator, states, edges, out_x, f"a{i}")
                answered = _attack(everyone, puts, k, submit=i < 3)
                assert not answered, f"a submission of {answered} was answered"
                # The same hold the ground station sent: replayed, under its key, from a UAV.
                evil.put(k.command("ops"), encode(hold))
                # ... and by the ground station itself: a duplicate, taken once already.
                sw.gcs.z.put(k.command("ops"), encode(hold))
                sw.pump(0.2)
            assert all(not list(s.info.peers_zid()) for s in strangers.values())

            # What got past Zenoh (the UAV certificate under its own keys) was refused by
            # every other agent, the coordinator included, and reported.
            def refused(text: str) -> set[int | None]:
                return {e.uav for e in sw.events("refused") if text in e.text and e.t >= t2}

            others = members - {attacker}
            for what, text in [
                ("a state naming another UAV", f"names UAV {victim}"),
                ("a plan 2 km out", "Decision.dests[0].x: "),
                ("a plan from a UAV not the coordinator", f"Decision from {attacker!r}, not"),
                ("a target status from it", f"TargetStatus from {attacker!r}, not"),
            ]:
                sw.wait(lambda t=text: others <= refused(t), 20, f"every agent refusing {what}")
            # And the UAV whose certificate it is hears its own keys used by someone else.
            own = f"UAV {attacker}'s own key from another session"
            sw.wait(lambda: attacker in refused(own), 20, "the certificate's owner noticing")
            for _ in range(15):
                sw.pump(0.1)
            t3 = time.time()
        finally:
            for s in everyone.values():
                s.close()

        phases = _phases(sw, t3 - 2.0)
        assert set(phases) == members and set(phases.values()) == {"ready"}, phases
        heard = list(zip(sw.received, sw.received_at, strict=True))
        after = [m for m, t in heard if t > t2]
        assert not [m for m in after if isinstance(m, Event) and m.code in ("hold", "taken_over")]
        assert not [m for m in after if isinstance(m, State) and m.phase in ("leaving", "left")]
        # No agent decided anything, and the forgeries it heard were only ever refused.
        earlier = {m.r for m, t in heard if isinstance(m, Decision) and t <= t2}
        decided = [
            m
            for m in after
            if isinstance(m, Decision) and m.reason != FORGED and m.r not in earlier
        ]  # the coordinator repeats its latest decision every 2 s
        assert not decided, decided
        accepted = [m for m in after if isinstance(m, TargetStatus) and m.reason != FORGED]
        assert not accepted, accepted
        latest = _latest_states(sw)
        assert all(latest[u].version == states[u].version for u in members), latest
        assert all(p.poll() is None for p in sw.agents.values())

        # Ground truth: nobody moved, nobody flew off 2 km, every edge within r_c.
        now_at = sw.truth.positions_at(time.time())
        moved = {u: math.dist(before[u], now_at[u]) for u in members}
        assert max(moved.values()) < 5.0, moved
        longest = max(length for _, length in sw.truth.edge_lengths())
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth"

        # Refused, logged: each stranger's handshake left a line in the agents' own logs.
        logs = "".join((tmp_path / f"agent{u}.log").read_text(errors="replace") for u in members)
        for who, line in HANDSHAKE_REFUSALS.items():
            assert line in logs, f"no agent logged refusing {who} ({line!r})"
        assert "zenoh_link_tls" in logs

        # The ground station's CLI on the secured swarm, as on an open one.
        gcs = [sys.executable, "-m", "tpmp", "gcs", "--swarm", str(sw.files.swarm)]
        bad = subprocess.run(
            [*gcs, "--identity", "nobody", "status", "--once"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert bad.returncode == 2 and "gcs-nobody.pem: no cert" in bad.stderr, bad.stderr
        t4 = time.time()
        cli = subprocess.run(
            [*gcs, "--identity", "ops", "command", "hold"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert cli.returncode == 0, cli.stderr
        sw.wait(
            lambda: set(_phases(sw, t4).values()) == {"hold"} and set(_phases(sw, t4)) == members,
            30,
            "every agent holds on the CLI's command",
        )
        status = subprocess.run(
            [*gcs, "status", "--once"], capture_output=True, text=True, timeout=60
        )
        assert status.returncode == 0, status.stderr
        assert status.stdout.count("hold") >= len(members), status.stdout

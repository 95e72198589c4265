"""Issue 12's last live row: one agent's Zenoh links blackholed for 10 s in a flying swarm.

Every Zenoh link of the cut-off agent runs through a userspace TCP relay
(:mod:`tests.relay`): its peers and the ground station reach its endpoint
through the relay, and it reaches theirs through the relay. Freezing the
relay stops every byte while the TCP connections stay open, as a radio link
that fades out does. The issue saw the cut-off agent fly its leg on (an
edge of 90 m in ground truth); on issue 12's protocol it braked, but then,
hearing no one, "recovered" its four peers one by one by itself (topology
versions 1-3 of a swarm of one) and never took the swarm's decisions again.
Every figure here is ground truth: the mock autopilots' own positions, read
from their observer ports.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import re
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from agent.config import load
from agent.messages import Alarm, Decision, Event, State, TargetStatus
from agent.protocol import Phase, Publish
from agent.zenoh_bus import ZenohBus
from experiments.scenario import Scenario
from gcs.local import free_port_base
from gcs.session import SwarmInfo
from planner import Topology
from tests.agent.harness import Harness, swarm_config
from tests.agent.swarm_proc import Swarm, small_swarm
from tests.conditions import wait_until
from tests.relay import Relay
from tests.security.helpers import CHAIN, POSITIONS, raw_session

pytestmark = pytest.mark.live

PARTITION_S = 10.0
"""How long the cut-off agent hears nothing and is heard by no one."""


# -- the protocol's part, on the sans-IO harness -------------------------------------------

AREA = [[-500, -500], [500, -500], [500, 500], [-500, 500]]


class Partitioned(Harness):
    """The harness with a partition: nothing crosses between ``cut_off`` and the rest.

    Zenoh's part is played as the live system does it: after the lease, each
    side's liveliness tokens vanish on the other side; at the heal they come back.
    """

    def __init__(self, cfg: Any, seed: int, **kw: Any) -> None:
        self.cut_off: set[int] = set()
        self.decided: list[tuple[int, Decision]] = []
        super().__init__(cfg, seed, **kw)

    def handle(self, src: int, actions: list[Any]) -> None:
        for a in actions:
            if isinstance(a, Publish) and isinstance(a.msg, Decision) and src not in self.silent:
                self.decided.append((src, a.msg))
        super().handle(src, actions)

    def _enqueue(
        self, dst: int, msg: Any, sender: int | str | None, payload: bytes | None = None
    ) -> None:
        if self.cut_off and (dst in self.cut_off) != (sender in self.cut_off):
            return
        super()._enqueue(dst, msg, sender, payload)

    def tokens(self, lost: bool) -> None:
        """Each side's tokens vanish (``lost``) or come back, as seen from the other."""
        rest = [u for u in self.protos if u not in self.cut_off]
        for a in self.cut_off:
            for b in rest:
                for me, other in ((a, b), (b, a)):
                    p = self.protos[me]
                    self.handle(me, (p.peer_lost if lost else p.peer_alive)(other, self.now))

    def cut(self, uavs: set[int], lease_s: float = 1.0) -> None:
        """Nothing crosses between ``uavs`` and the rest from now; the tokens go after the lease."""
        self.cut_off = set(uavs)
        self.wait(lease_s)
        self.tokens(lost=True)

    def heal(self) -> None:
        """Bytes cross again and the tokens come back."""
        self.tokens(lost=False)
        self.cut_off = set()

    def wait(self, seconds: float) -> None:
        end = self.now + seconds
        self.run_until(lambda: self.now >= end, seconds + 1)

    def brake_check(self) -> None:
        """At every step: no configured Ẽ edge over r_c between UAVs that count each other in."""
        snaps = self.snaps()
        for u, p in snaps.items():
            if not p.member:
                continue
            for v in self.cfg.topology.neighbors(u):
                if snaps[v].member and u in snaps[v].members and v in p.members:
                    d = math.dist(self.position(u), self.position(v))
                    assert d <= self.cfg.r_c + 1e-6, f"t={self.now:.2f}: ({u}, {v}) is {d:.2f} m"


def chain(k: int = 5) -> Partitioned:
    topo = Topology(range(k), [(i, i + 1) for i in range(k - 1)])
    pos = {i: (50.0 * i, 0.0) for i in range(k)}
    cfg = swarm_config(topo, pos, margin=2.0, area=AREA)
    return Partitioned(cfg, seed=7, fly=True, check=Partitioned.brake_check)


def flying(h: Partitioned, x: float, y: float) -> int | None:
    reply = h.submit(x, y)
    assert reply.accepted, reply
    h.run_until(lambda: any(d.outcome == "committed" for d in h.decisions), 10)
    d = next(d for d in h.decisions if d.outcome == "committed")
    h.run_until(lambda: h.now > d.t_dep + 1.5, 10)
    assert h.snap(4).phase is Phase.MOVING
    return reply.target_id


def covered(h: Partitioned, tid: int | None) -> bool:
    return any(
        isinstance(m, TargetStatus) and m.target_id == tid and m.status == "covered"
        for m in h.published
    )


def test_a_uav_cut_off_alone_holds_decides_nothing_and_then_takes_the_swarms_word() -> None:
    """Before the quorum, the cut-off UAV "recovered" its four peers one by one by itself."""
    h = chain()
    tid = flying(h, 250.0, 100.0)
    cut = 4
    t0 = h.now
    h.cut({cut})
    h.wait(9.0)
    p = h.snap(cut)
    assert not p.quorum and h.snap(0).quorum
    assert p.phase is Phase.HOLD, p
    assert (
        h.holds[cut] and min(_hold_times(h, cut, t0)) - t0 <= h.cfg.timing.neighbor_timeout_s + 0.1
    )
    mine = [d for src, d in h.decided if src == cut]
    assert not mine, f"UAV {cut} decided while cut off: {[d.change for d in mine]}"
    h.heal()
    # the swarm's side recovered without it meanwhile; healed, the UAV learns it and goes home
    assert any(d.change == f"UAV {cut} left" for d in h.decisions)
    h.run_until(lambda: cut in h.departed, 10)
    assert h.departed[cut].fly_home and h.snap(cut).membership.value == "left"
    assert any(
        isinstance(m, Event) and m.code == "member_back" and m.uav == cut for m in h.published
    )
    h.run_until(lambda: covered(h, tid), 120)
    assert not [d for src, d in h.decided if src == cut]


def test_a_short_partition_heals_into_the_same_swarm() -> None:
    """Tokens lost and back before anyone recovered: every side takes the other back."""
    h = chain()
    tid = flying(h, 250.0, 100.0)
    cut = 4
    h.cut({cut})
    h.wait(0.5)
    assert all(h.snap(u).phase is Phase.HOLD for u in h.protos)
    assert h.snap(0).gone and h.snap(cut).gone
    h.heal()
    h.run_until(lambda: all(not h.snap(u).gone for u in h.protos), 2)
    assert all(h.snap(u).version == 0 for u in h.protos), "nobody recovered: the same Ẽ"
    h.run_until(lambda: covered(h, tid), 180)  # the fault hold ended by itself
    assert not [d for src, d in h.decided if src == cut]


def test_a_minority_decides_nothing_the_majority_recovers() -> None:
    """Two of five cut off together: the three recover, the two hold; both sides count right."""
    h = chain()
    flying(h, 250.0, 100.0)
    h.cut({3, 4})
    h.wait(9.0)
    assert h.snap(0).quorum and not h.snap(3).quorum and not h.snap(4).quorum
    assert not [d for src, d in h.decided if src in (3, 4)]
    h.heal()
    h.run_until(lambda: 3 in h.departed and 4 in h.departed, 10)
    assert [d.change for d in h.decisions if d.outcome == "topology"] == [
        "UAV 3 left",
        "UAV 4 left",
    ]


def _hold_times(h: Partitioned, uav: int, since: float) -> list[float]:
    """When ``uav`` published a hold event since ``since``."""
    return [
        m.t
        for m in h.published
        if isinstance(m, Event) and m.code == "hold" and m.uav == uav and m.t >= since
    ]


# -- a narrow link: the bus alone ---------------------------------------------------------


def test_a_congested_link_never_stalls_the_agent_loop() -> None:
    """Reliable puts onto a link that stopped carrying bytes return at once; the outbox waits.

    A long lease keeps Zenoh from giving the link up, so once the buffers on
    the way (about 11 MB on loopback) are full a ``BLOCK`` put waits until
    ``wait_before_close``: measured 5.0 s with the put made directly, as the
    agent's loop made it before the outbox.
    """
    port = free_port_base(3, socket.SOCK_STREAM)
    cfg = swarm_config(CHAIN, POSITIONS, zenoh_base=port, name="narrow")
    cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(cfg.zenoh, lease_ms=60_000))
    with Relay() as relay:
        via = relay.route(("127.0.0.1", port), buffer_bytes=4096)
        bus = ZenohBus(cfg, 0, queue.Queue())
        peer = raw_session([f"tcp/127.0.0.1:{via}"])
        heard: list[int] = []
        sub = peer.declare_subscriber("tpmp/narrow/**", lambda s: heard.append(1))
        try:
            small = Alarm(t=time.time(), uav=0, kind="edge", peer=1, length=60.0)
            wait_until(lambda: bus.publish(small) or heard, 10, 0.1, what="the peer hears the bus")
            relay.freeze()
            dests = [(u, float(u), 0.0) for u in range(2000)]
            bulky = Decision(r=2, outcome="aborted", target_id=1, dests=dests)  # 36 kB
            longest = 0.0
            flood_end = time.monotonic() + 8.0
            while time.monotonic() < flood_end:
                t = time.monotonic()
                bus.publish(bulky)
                bus.publish(State(uav=0, t=time.time(), phase="moving"))
                longest = max(longest, time.monotonic() - t)
                if bus.outbox.stalled_s() > 0.5:
                    break
            # the link really is congested: the sender thread is stuck, puts wait behind it
            stuck = lambda: bus.outbox.stalled_s() > 0.5  # noqa: E731
            wait_until(stuck, 5, what="the sender thread stuck (else the test proves nothing)")
            assert bus.outbox.pending() > 0
            assert longest < 1.0, f"a publish waited {longest:.2f} s on the congested link"
            n = len(heard)
            relay.thaw()  # the link carries bytes again within wait_before_close: nothing is lost
            wait_until(lambda: len(heard) > n, 10, what="the outbox drained after the congestion")
        finally:
            relay.thaw()
            sub.undeclare()
            peer.close()
            t = time.monotonic()
            bus.close()
            assert time.monotonic() - t < 3.0, "closing waited on the congested link"


# -- the live swarm -----------------------------------------------------------------------


class PartitionedSwarm(Swarm):
    """A live swarm whose agent ``cut`` reaches everyone, and is reached, only through a relay.

    The peers and the ground station read ``swarm.toml``, where ``cut``'s
    endpoint is the relay's; ``cut`` reads ``cut.toml``, where its own
    endpoint is real and everyone else's is the relay's.
    """

    def __init__(self, scenario: Scenario, tmp: Path, cut: int, relay: Relay, **kw: Any) -> None:
        super().__init__(scenario, tmp, **kw)
        self.cut = cut
        self.relay = relay
        self.deciders: list[tuple[object, Decision]] = []
        # Gossip would tell the peers the cut-off agent's own endpoint, and they would dial it
        # around the relay; on the air there is no way around a dead link.
        zenoh_file = tmp / "zenoh.json5"
        zenoh_file.write_text("{ scouting: { gossip: { enabled: false } } }\n")
        text = self.files.swarm.read_text().replace(
            "[zenoh]\n", f'[zenoh]\nconfig_file = "{zenoh_file}"\n', 1
        )
        real = {u.id: u.zenoh_listen for u in self.cfg.uavs}
        via = {
            u: f"tcp/127.0.0.1:{relay.route(('127.0.0.1', _port(ep)))}" for u, ep in real.items()
        }
        self.real_port = {u: _port(ep) for u, ep in real.items()}
        self.relay_port = {u: _port(ep) for u, ep in via.items()}
        self.cut_file = tmp / "cut.toml"
        self.cut_file.write_text(_swap(text, {u: via[u] for u in real if u != cut}))
        self.files.swarm.write_text(_swap(text, {cut: via[cut]}))
        self.info = SwarmInfo.load(self.files.swarm)
        self.cfg = load(self.files.swarm)

    def pump(self, timeout_s: float = 0.1) -> None:
        """Collect what the swarm published, and who published each decision."""
        for t, key, msg, _ in self.gcs.drain(timeout_s):
            if msg is not None:
                self.received.append(msg)
                self.received_at.append(t)
                if isinstance(msg, Decision):
                    self.deciders.append((self.gcs.keys.sender(key), msg))

    def decided_by(self, uav: int) -> list[str]:
        """The decisions ``uav`` published (the coordinator's alone should be heard)."""
        return [f"r={d.r} {d.outcome} {d.change}" for who, d in self.deciders if who == uav]

    def start_agent(self, uav: int, *, join: bool = False) -> subprocess.Popen[bytes]:
        if uav != self.cut:
            return super().start_agent(uav, join=join)
        args = ["agent", "--config", str(self.cut_file), "--id", str(uav)]
        p = self._spawn(f"agent{uav}", *args)
        self.agents[uav] = p
        return p

    def leaks(self) -> list[str]:
        """The cut-off agent's TCP connections that do not run through the relay."""
        pid = self.agents[self.cut].pid
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if m := re.fullmatch(r"socket:\[(\d+)\]", target):
                inodes.add(m[1])
        relay_ports = set(self.relay_port.values())
        out = []
        for lport, rport, state, inode in _tcp_table():
            if inode not in inodes or state != "01":  # 01: ESTABLISHED
                continue
            if rport in relay_ports:
                continue  # we dialled a peer through the relay
            if lport == self.real_port[self.cut] and rport in self.relay.upstream_ports():
                continue  # the relay carries a peer's connection to us
            out.append(f"127.0.0.1:{lport} <-> 127.0.0.1:{rport}")
        return out


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def _swap(toml: str, endpoints: dict[int, str]) -> str:
    """``toml`` with the ``zenoh_listen`` of the UAVs in ``endpoints`` replaced."""
    blocks = toml.split("[[uav]]")
    out = blocks[:1]
    for block in blocks[1:]:
        found = re.search(r"^id = (\d+)$", block, re.M)
        assert found is not None, block
        uav = int(found[1])
        if uav in endpoints:
            new = f'zenoh_listen = "{endpoints[uav]}"'
            block = re.sub(r'^zenoh_listen = ".*"$', new, block, flags=re.M)  # noqa: PLW2901
        out.append(block)
    return "[[uav]]".join(out)


def _tcp_table() -> list[tuple[int, int, str, str]]:
    """``(local port, remote port, state, inode)`` of every IPv4 TCP socket of this machine."""
    rows = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        rows.append((int(f[1].split(":")[1], 16), int(f[2].split(":")[1], 16), f[3], f[9]))
    return rows


def track(sw: Swarm, uav: int) -> list[tuple[float, float, float]]:
    """``(t, x, y)`` of ``uav`` in ground truth, in time order."""
    return sorted((t, x, y) for t, u, x, y in list(sw.truth.samples) if u == uav)


def speed_at(points: list[tuple[float, float, float]], t: float, window_s: float = 0.3) -> float:
    """Ground speed around ``t``, from the positions ``window_s`` apart."""
    before = [p for p in points if t - window_s <= p[0] <= t]
    if len(before) < 2:
        return math.nan
    (t0, x0, y0), (t1, x1, y1) = before[0], before[-1]
    return math.dist((x0, y0), (x1, y1)) / (t1 - t0) if t1 > t0 else math.nan


def braking_started(sw: Swarm, uav: int, since: float, within_s: float) -> float | None:
    """When ``uav`` flew fastest in ``[since, since + within_s]``: its brakes went on then.

    Unheld, every leg here accelerates or cruises for far longer than that.
    None if it hardly moved.
    """
    points = [p for p in track(sw, uav) if since <= p[0] <= since + within_s]
    speeds = [(speed_at(track(sw, uav), t), t) for t, _, _ in points]
    speeds = [(v, t) for v, t in speeds if math.isfinite(v)]
    if not speeds or max(speeds)[0] < 2.0:
        return None
    return max(speeds)[1]


def at_rest(sw: Swarm, uav: int, t: float) -> bool:
    return speed_at(track(sw, uav), t, 0.5) < sw.cfg.timing.rest_speed_m_s


def longest_edge_of(sw: Swarm, uav: int, t0: float, t1: float) -> tuple[float, float]:
    """The longest configured Ẽ edge of ``uav`` over ``[t0, t1]`` in ground truth, and when.

    The configured edges, whatever the swarm decided meanwhile: this is the
    edge the issue measured at 90 m.
    """
    latest: dict[int, tuple[float, float]] = {}
    worst = (0.0, t0)
    nbrs = sw.cfg.topology.neighbors(uav)
    for t, u, x, y in sorted(sw.truth.samples):
        latest[u] = (x, y)
        if t0 <= t <= t1 and uav in latest:
            for v in nbrs:
                if v in latest and (d := math.dist(latest[uav], latest[v])) > worst[0]:
                    worst = (d, t)
    return worst


def events_of(sw: Swarm, uav: int) -> list[str]:
    return [f"{m.code}: {m.text}" for m in sw.received if isinstance(m, Event) and m.uav == uav]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_partitioned_agent_holds_by_itself_and_the_swarm_carries_on(tmp_path: Path) -> None:
    """The cut-off agent brakes within ~2 s by itself, decides nothing, and is no one's after.

    The swarm's side holds too, recovers without it (it is lost, for all the
    swarm can tell), and once the partition heals it takes the coordinator's
    word: it is out of Ẽ and returns to launch. The swarm's hold, a fault's,
    ends by itself (issue 12: no operator's ``resume``); a target later, no Ẽ
    edge has been over r_c in ground truth.
    """
    scenario = small_swarm(5, 7)
    topo = Topology([u.id for u in scenario.uavs], scenario.edges)
    cut = max(u for u in topo.ids if topo.degree(u) == 1 and u != 0)  # a leaf, not the coordinator
    with (
        Relay() as relay,
        PartitionedSwarm(scenario, tmp_path, cut, relay, area_half_m=500.0) as sw,
    ):
        sw.wait(sw.ready, 120, "every agent in formation")
        assert not sw.leaks(), f"links around the relay: {sw.leaks()}"
        reply = sw.submit(300.0, 260.0)
        assert reply.accepted, reply
        tid = reply.target_id

        def flying() -> bool:
            d = next(
                (m for m in sw.received if isinstance(m, Decision) and m.target_id == tid), None
            )
            return d is not None and d.outcome == "committed" and time.time() > d.t_dep + 4.0

        sw.wait(flying, 60, f"target {tid}'s plan under way")
        relay.freeze()
        t_freeze = time.time()
        sw.wait(lambda: time.time() > t_freeze + PARTITION_S, PARTITION_S + 5, "the partition")
        assert not sw.leaks(), f"links around the relay: {sw.leaks()}"
        assert relay.forwarded_while_frozen == 0
        speeds = {u: speed_at(track(sw, u), t_freeze) for u in topo.ids}
        brakes = {u: braking_started(sw, u, t_freeze, PARTITION_S) for u in topo.ids}
        relay.thaw()
        t_heal = time.time()

        # the cut-off agent braked by itself within about a second or two; so did the others
        assert speeds[cut] > 3.0, f"UAV {cut} was not flying its leg: {speeds}"
        bound = sw.cfg.timing.neighbor_timeout_s + 1.5  # the silence, then the autopilot's lag
        late = {
            u: b - t_freeze for u, b in brakes.items() if b is not None and b - t_freeze > bound
        }
        assert brakes[cut] is not None, f"UAV {cut} was not flying its leg: {speeds}"
        assert not late, (
            f"braking after the freeze at {t_freeze:.2f}: {brakes} (speeds {speeds})\n"
            f"{sw.log_tails()}"
        )
        assert at_rest(sw, cut, t_heal), f"UAV {cut} still flies at the heal"
        longest_cut, when = longest_edge_of(sw, cut, t_freeze, t_heal)
        assert longest_cut <= sw.cfg.r_c, f"UAV {cut}'s edge reached {longest_cut:.1f} m at {when}"

        # healed: the cut-off UAV takes the coordinator's word; the swarm resumes and covers
        def settled() -> bool:
            mine = [m for m in sw.received if isinstance(m, State) and m.uav == cut]
            if not mine or mine[-1].t < t_heal:
                return False
            swarm = [m for m in sw.received if isinstance(m, State) and m.uav == 0]
            return mine[-1].phase == "left" or (
                bool(swarm) and swarm[-1].version == mine[-1].version
            )

        sw.wait(settled, 30, f"UAV {cut} back in the swarm, or out of it")
        last = [m for m in sw.received if isinstance(m, State) and m.uav == cut][-1]
        if last.phase == "left":
            sw.exits_ok.add(cut)  # it flies home and its agent ends once it has landed
        assert not sw.decided_by(cut), f"UAV {cut} decided while cut off: {sw.decided_by(cut)}"

        # no operator: the hold was a fault's, and it ends by itself (a recovery without the
        # cut-off UAV lifts it, or the fault clears once everyone is heard again and at rest)
        def resumed() -> bool:
            d = sw.changes()[-1] if sw.changes() else None
            members = d.members if d is not None else sorted(topo.ids)
            version = d.version if d is not None else 0
            st = {m.uav: m for m in sw.received if isinstance(m, State)}
            return all(
                u in st and st[u].t > t_heal and st[u].phase == "ready" and st[u].version == version
                for u in members
            )

        sw.wait(resumed, 30, "every member ready again, by itself")
        t_ready = time.time()
        reply = sw.submit(-150.0, 120.0)
        assert reply.accepted, reply
        tid2 = reply.target_id
        sw.wait(lambda: tid2 in sw.statuses("covered"), 150, f"target {tid2} covered")
        assert not sw.decided_by(cut), f"UAV {cut} decided: {sw.decided_by(cut)}"
        alive = [u for u, p in sw.agents.items() if p.poll() is None or u in sw.exits_ok]
        assert sorted(alive) == sorted(topo.ids), sw.log_tails()
        assert sw.agents[cut].poll() in (None, 0), sw.log_tails()
        longest, when = sw.longest_live_edge()
        assert longest <= sw.cfg.r_c, f"an edge reached {longest:.2f} m in ground truth at {when}"
        print(
            f"\npartition of UAV {cut} ({speeds[cut]:.1f} m/s at the freeze): braking after "
            + ", ".join(f"{u}: {b - t_freeze:.2f} s" for u, b in sorted(brakes.items()) if b)
            + f"; its longest edge {longest_cut:.1f} m; it ended {last.phase} "
            f"(version {last.version}); the swarm ready {t_ready - t_heal:.1f} s after the heal, "
            f"by itself; the longest live edge {longest:.1f} m"
        )

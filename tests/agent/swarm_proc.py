"""A real swarm for system tests: gcs.local's processes, heard through a ground-station session."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

from agent.config import load
from agent.messages import Decision, Event, Message, Routes, TargetStatus, TargetSubmit
from experiments.scenario import Scenario, UavSpec
from gcs.local import LocalSwarm
from gcs.session import GcsError, Session, SwarmInfo
from gcs.view import TopologyTimeline
from planner import Topology
from tests.planner.swarms import random_swarm

__all__ = [
    "FAST_CLIMB",
    "FAST_DESCENT",
    "LOW_RTL",
    "OBSERVER_REDIAL",
    "Swarm",
    "climb_fast",
    "fast_vertical",
    "observer_info",
    "small_swarm",
]

FAST_CLIMB: dict[str, dict[str, float]] = {
    "ardupilot": {"WPNAV_SPEED_UP": 800, "WPNAV_ACCEL_Z": 400},  # cm/s, cm/s²
    "px4": {"MPC_Z_VEL_MAX_UP": 8.0, "MPC_ACC_UP_MAX": 8.0},  # m/s, m/s²
}
"""Climb limits for the mock vehicles of a test swarm: 8 m/s up, within each firmware's range.

Take-off is not what these tests are about, and at the firmware defaults
(2.5 m/s and 1 m/s² on ArduCopter, 3 m/s on PX4) the climb to the swarm's
altitude is most of every swarm's start-up. Horizontal limits stay the defaults.
"""
FAST_DESCENT: dict[str, dict[str, float]] = {
    "ardupilot": {"WPNAV_SPEED_DN": 300, "LAND_SPEED": 200},  # cm/s
    "px4": {"MPC_Z_VEL_MAX_DN": 3.0, "MPC_LAND_SPEED": 2.0},  # m/s
}
"""Descent limits for a test whose vehicle lands but is not about landing (2 m/s to touch-down).

At the defaults the last 10 m take 20 s on ArduCopter (LAND_SPEED 0.5 m/s),
14 s on PX4 (0.7 m/s).
"""


LOW_RTL: dict[str, dict[str, float]] = {
    "ardupilot": {"RTL_ALT": 1000},  # cm
    "px4": {"RTL_RETURN_ALT": 10.0},  # m
}
"""A return altitude below the swarm's (20 m and up): a return to launch flies home level.

At the defaults (60 m on PX4, 15 m on ArduCopter) a test's vehicle climbs
first, and then comes down all the way at the landing speed.
"""


def climb_fast(sitl: Path, flavour: str, *, descent: bool = False) -> None:
    """Give every vehicle of the fleet file ``sitl`` the :data:`FAST_CLIMB` limits at boot.

    With ``descent``, :data:`FAST_DESCENT` and :data:`LOW_RTL` too (for a test
    whose vehicles land or return but that is not about either).
    """
    limits = {**FAST_CLIMB[flavour]}
    if descent:
        limits |= FAST_DESCENT[flavour] | LOW_RTL[flavour]
    params = "".join(f"{k} = {v}\n" for k, v in limits.items())
    with sitl.open("a") as f:  # the mock's [params] table: each vehicle's parameters at boot
        f.write(f"\n[params]\n{params}")


def fast_vertical(flavour: str) -> tuple[tuple[str, float], ...]:
    """:data:`FAST_CLIMB` and :data:`FAST_DESCENT` for ``flavour``, as ``FleetConfig.params``."""
    return (*FAST_CLIMB[flavour].items(), *FAST_DESCENT[flavour].items())


def small_swarm(k: int, seed: int) -> Scenario:
    """A random tree of ``k`` UAVs in formation, no targets (the tests send them)."""
    topo, pos = random_swarm(k, seed, spread=0.85)
    uavs = tuple(UavSpec(u, round(pos[u][0], 2), round(pos[u][1], 2)) for u in topo.ids)
    return Scenario(50.0, 70.0, 8.0, uavs, topo.edges, ())


OBSERVER_REDIAL = "#retry_period_init_ms=100;retry_period_max_ms=250"
"""Zenoh endpoint options: redial an endpoint not yet listening every 0.1 to 0.25 s."""


def observer_info(info: SwarmInfo) -> SwarmInfo:
    """``info`` with the agents' endpoints redialled at :data:`OBSERVER_REDIAL`.

    Zenoh backs off between dials of an endpoint that refuses (1, 2, then 4 s), so a
    session opened before the agents listen reaches them seconds late, after their
    first announcements. Only the observer's dialling changes: no agent, no setting.
    """
    agents = tuple(
        e if e in info.zenoh.connect or "#" in e else e + OBSERVER_REDIAL for e in info.endpoints
    )
    return dataclasses.replace(info, endpoints=agents)


class Swarm(LocalSwarm):
    """`tpmp sitl` + one `tpmp agent` per UAV, and a session that hears everything they publish."""

    def __init__(
        self,
        scenario: Scenario,
        tmp: Path,
        *,
        flavour: str = "px4",
        reserves: tuple[UavSpec, ...] = (),
        fast_climb: bool = True,
        fast_descent: bool = False,
        **swarm: Any,
    ) -> None:
        super().__init__(scenario, tmp, flavour=flavour, reserves=reserves, **swarm)
        if fast_climb or fast_descent:
            climb_fast(self.files.sitl, flavour, descent=fast_descent)
        self.cfg = load(self.files.swarm)
        self.out: dict[int, float] = {}  # UAVs taken out on purpose, and when
        self.exits_ok: set[int] = set()  # agents that may exit
        self.received: list[Message] = []
        self.received_at: list[float] = []

    def __enter__(self) -> Swarm:
        # The session listens before the agents start, and dials each until it answers: an
        # agent announces some things once (``standby`` about 2 s after its start), which a
        # session opened after them, or still backing off between dials, misses.
        self.gcs = Session(observer_info(self.info))
        try:
            super().__enter__()
        except BaseException:
            self.gcs.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.gcs.close()
        super().__exit__(*exc)

    def pump(self, timeout_s: float = 0.1) -> None:
        """Collect what the swarm published."""
        for t, _, msg, _ in self.gcs.drain(timeout_s):
            if msg is not None:
                self.received.append(msg)
                self.received_at.append(t)

    def wait(self, pred: Any, timeout_s: float, what: str) -> None:
        deadline = time.time() + timeout_s
        while not pred():
            if time.time() > deadline:
                raise AssertionError(f"timed out waiting for {what}\n{self.log_tails()}")
            self.pump()
            dead = set(self.dead_agents()) - self.exits_ok
            assert not dead, f"agents {sorted(dead)} exited\n{self.log_tails()}"

    def ready(self) -> bool:
        states = {m.uav: m for m in self.received if type(m).__name__ == "State"}
        members = set(self.cfg.topology.ids)
        return members <= set(states) and all(states[u].phase == "ready" for u in members)

    def changes(self) -> list[Decision]:
        """Topology decisions heard, one per version, in order."""
        seen: dict[int, Decision] = {}
        for m in self.received:
            if isinstance(m, Decision) and m.outcome == "topology":
                seen.setdefault(m.version, m)
        return [seen[v] for v in sorted(seen)]

    def switched(self, change: str) -> Decision | None:
        """The topology decision whose change text contains ``change``, once its switch is past."""
        d = next((d for d in self.changes() if change in d.change), None)
        return d if d is not None and time.time() >= d.t_switch else None

    def routes_agree(self, d: Decision) -> bool:
        """Every member's latest routes are of ``d``'s version and the shortest paths over it."""
        topo = Topology(d.members, d.edges)
        latest: dict[int, Routes] = {}
        for m in self.received:
            if isinstance(m, Routes):
                latest[m.uav] = m
        return all(
            (r := latest.get(u)) is not None
            and r.version == d.version
            and r.table == sorted(topo.routing_table(u).items())
            for u in topo.ids
        )

    def timeline(self) -> TopologyTimeline:
        """Ẽ over time as the swarm published it, with the UAVs the test took out."""
        tl = TopologyTimeline(self.cfg.topology.edges)
        for m in self.received:
            tl.add(m)
        for u, since in self.out.items():
            tl.out(u, since)
        return tl

    def longest_live_edge(self) -> tuple[float, float]:
        """The longest edge in force over the whole run, in ground truth, and when."""
        tl = self.timeline()
        latest: dict[int, tuple[float, float]] = {}
        worst = (0.0, 0.0)
        cache: tuple[float, list[tuple[int, int]]] = (-math.inf, [])
        for t, u, x, y in sorted(self.truth.samples):
            latest[u] = (x, y)
            if t - cache[0] > 0.05:
                cache = (t, tl.edges_at(t))
            for a, b in cache[1]:
                if a in latest and b in latest:
                    d = math.dist(latest[a], latest[b])
                    if d > worst[0]:
                        worst = (d, t)
        return worst

    def submit(self, x: float, y: float) -> Any:
        for _ in range(10):
            try:
                reply = self.gcs.submit(TargetSubmit(x=x, y=y), timeout_s=3.0)
            except GcsError:
                continue
            if reply.accepted or "not the" not in reply.reason:
                return reply
            self.pump(0.5)  # a coordinator is being elected: keep listening meanwhile
        raise AssertionError("no coordinator answered")

    def statuses(self, status: str) -> dict[int, TargetStatus]:
        return {
            m.target_id: m
            for m in self.received
            if isinstance(m, TargetStatus) and m.status == status and m.target_id is not None
        }

    def events(self, code: str) -> list[Event]:
        return [m for m in self.received if isinstance(m, Event) and m.code == code]

    def wait_event(
        self, code: str, uav: int, timeout_s: float, what: str, since: float = -math.inf
    ) -> Event:
        """Wait for UAV ``uav``'s first event ``code`` stamped at ``since`` or later; return it."""

        def first() -> Event | None:
            return next((e for e in self.events(code) if e.uav == uav and e.t >= since), None)

        self.wait(lambda: first() is not None, timeout_s, what)
        event = first()
        assert event is not None
        return event

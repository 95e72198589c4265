"""The records one agent's protocol keeps: the committed plan, targets, rounds, its part in a
round, and the frozen :class:`Snapshot` that tests and status views read.

Plain data (and the committed plan's questions on its own motion); :class:`~.view.SwarmView`
holds them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from agent.messages import XY, Message, RoundStart, State, Tp3Done
from agent.protocol.actions import Leg
from agent.protocol.states import Membership, Motion, Phase, RoundPhase
from agent.tpub import TpubRunner
from planner import Point
from planner.blend import Blend, Course, halt_time
from planner.blend import Motion as Flown
from planner.ulmc import Braked, Profile

if TYPE_CHECKING:
    from agent.protocol.motions import Pending

__all__ = ["Committed", "Part", "Round", "Snapshot", "Target", "pack", "xy"]


def xy(items: Iterable[XY]) -> dict[int, Point]:
    """``[id, x, y]`` triples as a mapping."""
    return {i: (x, y) for i, x, y in items}


def pack(d: dict[int, Point]) -> list[XY]:
    """A mapping of positions as sorted ``[id, x, y]`` triples."""
    return [(i, p[0], p[1]) for i, p in sorted(d.items())]


@dataclass(slots=True)
class Committed:
    """The swarm's agreed state after the last decided round."""

    r: int
    dests: dict[int, Point]
    starts: dict[int, Point]
    t_dep: float
    t_move: float
    profile: Profile | Braked
    plan_targets: dict[int, Point] = field(default_factory=dict)
    waiting: list[XY] = field(default_factory=list)
    before: Committed | None = None
    """The plan this one replaced, braked to rest, flown until ``t_dep``."""
    t_brake: float = 0.0
    blend: Blend | None = None
    """The swarm's blended motion into this plan's course (flown instead of the straight
    legs), when the plan took over from a running one without stopping."""
    _legs: dict[int, Leg] = field(default_factory=dict, init=False, repr=False, compare=False)
    """Each UAV's leg, built once (the plan's motion never changes; a blend's is costly)."""

    def __post_init__(self) -> None:
        if self.blend is not None and self.blend.halt_s is None:
            # the whole swarm's common stop time of a hold, once (each leg carries it)
            self.blend = replace(self.blend, halt_s=halt_time(self.blend))

    @property
    def motion(self) -> Flown:
        """What the swarm flies from ``t_dep``: the blend, or the straight course."""
        if self.blend is not None:
            return self.blend
        return Course(self.starts, self.dests, self.profile)

    @property
    def blend_end(self) -> float:
        """When the blend's window closes (the plan is then its straight course)."""
        return self.blend.t0 + self.blend.duration_s if self.blend is not None else -math.inf

    def position(self, uav: int, t: float) -> Point:
        """Where ``uav`` is on the committed plan at time ``t``."""
        if self.before is not None and t < self.t_dep:
            return self.before.position(uav, t)
        if self.blend is not None:
            return self.blend.setpoint(uav, t)[0]
        s, _ = self.profile.progress(t)
        a, b = self.starts[uav], self.dests[uav]
        return (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]))

    def braked(self, t_brake: float) -> Committed:
        """This plan stopped from ``t_brake`` on (its own braking segment is over by then)."""
        base = self.profile.base if isinstance(self.profile, Braked) else self.profile
        return Committed(
            self.r, self.dests, self.starts, self.t_dep, self.t_move, Braked(base, t_brake)
        )

    def leg(self, uav: int) -> Leg:
        """The leg ``uav`` flies."""
        leg = self._legs.get(uav)
        if leg is None:
            before = self.before.leg(uav) if self.before is not None else None
            mine = self.blend.only([uav]) if self.blend is not None else None
            leg = Leg(self.starts[uav], self.dests[uav], self.profile, before, mine)
            self._legs[uav] = leg
        return leg

    def running(self, t: float) -> bool:
        """True while the plan's common profile (or its blend) has not ended."""
        return t < (self.blend.t_end if self.blend is not None else self.profile.t_end)


@dataclass(slots=True)
class Target:
    """An accepted target: where, its place in the order, who sent it, how often planned.

    ``sender`` is the ground station whose key the submission came on (what the
    per-sender limit counts); ``source`` only the label the submission carried.
    """

    id: int
    x: float
    y: float
    seq: int
    source: str = ""
    sender: str = ""
    attempts: int = 0


@dataclass(slots=True)
class Round:
    """The coordinator's view of an open round."""

    start: RoundStart
    opened: float
    phase: RoundPhase = RoundPhase.TP3
    phase_since: float = 0.0
    root: int | None = None
    repeat: Message | None = None
    planning: Pending | None = None
    """The motion being planned off the call (:class:`~.actions.Compute`), once TP3 is done."""


@dataclass(slots=True)
class Part:
    """This UAV's part in a round."""

    start: RoundStart
    runner: TpubRunner


@dataclass(frozen=True, slots=True)
class Snapshot:
    """One agent's protocol state, frozen: what tests and status views read.

    The fields after ``leg`` (what tests read instead of the parts' internals):

    - ``member``: part of Ẽ (leaving included, until the recovery); ``held``: no committed
      leg is flown (hold, link lost, landing).
    - ``position``, ``velocity``: the latest telemetry.
    - ``alive``: the ids whose liveliness token is heard (this UAV's included);
      ``heard``: ``(uav, when)`` each peer's state last arrived (our clock);
      ``states``: each peer's latest state, by id.
    - ``quorum``: the members heard outnumber those lost by their tokens alone;
      ``backs``: whom this UAV backs for the recovery from ``version`` (-1: nobody).
    - ``departed``: ``(since, fly_home)`` once this UAV departed; ``clock_off``: why
      the clock is too far off the autopilot's (None: it is fine).
    - ``targets``: every accepted target as ``(id, x, y, seq)``, by id;
      ``open_targets``: how many have no final status; ``in_view_sent``: the open
      targets this UAV reported in view; ``join_requests``: the joiners asking.
    - ``t_switch``: when a topology change's new edges take over (-inf: none pending).
    - The coordinator's open round: ``round_r``, ``round_root`` (its KMA root) and
      ``round_planning`` (the token of the motion planned off the call), None without
      one; ``plan_s``: its latest planning time; ``braked_transitions``: the plans it
      decided that brake the swarm to rest first.
    - This UAV's part in a round: ``part_r``, ``part_dest`` (its TP3 destination so
      far) and ``part_done`` (its ``Tp3Done``, once sent), None without one.
    - The committed plan: ``starts``; ``t_dep``; ``t_move``; ``plan_end`` (its common profile's
      end); ``profile``; ``blend`` (the blended motion flown into its course, None: the
      straight legs) and ``blend_end`` (when the blend's window closes, -inf without one).
    """

    me: int
    membership: Membership
    motion: Motion
    phase: Phase
    hold_cause: str
    coordinator: int
    is_coordinator: bool
    version: int
    members: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    gone: tuple[int, ...]
    committed_r: int
    dests: tuple[XY, ...]
    pending: tuple[int, ...]
    waiting: tuple[int, ...]
    plan_targets: tuple[int, ...]
    final: tuple[tuple[int, str], ...]
    round_phase: RoundPhase | None
    in_round: bool
    link_ok: bool
    interrupted: bool
    leg: Leg
    member: bool
    held: bool
    position: Point
    velocity: Point
    alive: tuple[int, ...]
    heard: tuple[tuple[int, float], ...]
    states: tuple[State, ...]
    quorum: bool
    backs: int
    departed: tuple[float, bool] | None
    clock_off: str | None
    targets: tuple[tuple[int, float, float, int], ...]
    open_targets: int
    in_view_sent: tuple[int, ...]
    join_requests: tuple[int, ...]
    t_switch: float
    round_r: int | None
    round_root: int | None
    round_planning: int | None
    plan_s: float
    braked_transitions: int
    part_r: int | None
    part_dest: Point | None
    part_done: Tp3Done | None
    starts: tuple[XY, ...]
    t_dep: float
    t_move: float
    plan_end: float
    profile: Profile | Braked
    blend: Blend | None
    blend_end: float

"""TP3, Topology-Preserving Pre-Planning: destinations that let the root cover τ_new (Alg. 1).

Theory of operation
-------------------
Every UAV starts at its current destination. The root tries to approach τ_new
with NPTN; when it cannot, it asks its *bottleneck* neighbour for help, and so
on down the tree; a helper moves once and replies to the one who asked (Alg. 1,
``TPUB``). Our readings of the paper's gaps, each argued in
``docs/interpretations.md``:

* **Target points (Alg. 1 line 21, Lemma 6.3).** A UAV ``u`` with parent
  ``u_p`` asks its bottleneck ``b`` to approach ``u_p``'s position — for the
  root, ``u_p`` is τ_new itself. So every helper aims at its grandparent, and
  the root's helpers at τ_new. The target point is read when ``b`` steps, at
  the then current destination of ``u_p`` (which waits, so does not move).
* **Progress test (Alg. 1 line 9).** A UAV counts as movable when NPTN brings
  it closer to *its own* target point ``τ`` (not to τ_new) by at least
  ``min_step`` (1 cm, see :data:`MIN_STEP`): NPTN minimises the distance to
  ``τ``, and Theorem 6's argument is about each UAV approaching its own target
  point.
* **Parents are never bottlenecks** (Theorem 5); we exclude them explicitly so
  that rounding cannot create a request cycle.
* **Termination.** A help request that changes nothing (no destination moved, no
  target dropped anywhere below) cannot help on retry either: the asker gives up
  as well, and if that reaches the root TP3 raises. A step cap backs this up. In
  both cases :class:`~planner.errors.TerminationError` names the state; TP3
  never returns destinations that break an edge.

:func:`tpub_step` is one UAV's decision, from what it alone knows (its
destination, its target point, its neighbours' destinations, the targets it
covers, the obstacles); :func:`tp3` drives those steps over the whole tree in
the paper's depth-first order. The distributed agent runs the same step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from planner.errors import InfeasibleError, TerminationError
from planner.geometry import Disk, Point, bottleneck, nearest_point
from planner.topology import Topology

__all__ = [
    "AskHelp",
    "DropTarget",
    "Move",
    "Obstacle",
    "Step",
    "Stuck",
    "TP3Result",
    "default_max_steps",
    "tp3",
    "tpub_step",
]

MIN_STEP = 1e-2
"""Smallest approach to its target point, in metres, that counts as a move.

The paper moves on any gain, however small. Near a wedge of two circles the
gains of successive TPUB rounds shrink geometrically, and a tree being dragged
then spends thousands of steps on sub-millimetre moves (measured: 74 % of all
moves under 1 mm). A UAV whose best move is under 1 cm — far below what GPS
or an autopilot can hold — counts as unmovable and asks for help instead; on
the benchmark scenarios this cuts TPUB steps six-fold with no target given up.
"""


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A circle UAVs must stay out of: centre and safe radius in metres."""

    x: float
    y: float
    r: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.x, self.y, self.r)) or self.r < 0:
            raise InfeasibleError(f"bad obstacle ({self.x}, {self.y}, r={self.r})")


@dataclass(frozen=True, slots=True)
class Move:
    """The UAV moves its destination to ``destination`` (then replies, unless root)."""

    destination: Point


@dataclass(frozen=True, slots=True)
class DropTarget:
    """The UAV stops covering ``target`` (Alg. 1 line 19) and tries again."""

    target: int


@dataclass(frozen=True, slots=True)
class AskHelp:
    """The UAV asks its bottleneck neighbour ``uav`` to move (Alg. 1 line 21)."""

    uav: int


@dataclass(frozen=True, slots=True)
class Stuck:
    """The UAV can neither move nor name anyone to help; ``reason`` says why."""

    reason: str


Step = Move | DropTarget | AskHelp | Stuck
"""What one TPUB step decides."""


def tpub_step(
    position: Point,
    target_point: Point,
    neighbors: Mapping[int, Point],
    covered: Mapping[int, Point],
    *,
    r_c: float,
    r_s: float,
    obstacles: Sequence[Obstacle] = (),
    parent: int | None = None,
    min_step: float = MIN_STEP,
) -> Step:
    """One UAV's TPUB decision (Alg. 1 lines 8-23), from its own view only.

    Parameters
    ----------
    position : Point
        The UAV's current destination.
    target_point : Point
        The point it tries to approach: τ_new for the root, else the
        destination of its parent's parent (τ_new if its parent is the root).
    neighbors : mapping of int to Point
        Current destinations of its Ẽ-neighbours (radius ``r_c`` circles).
    covered : mapping of int to Point
        Targets it still covers (radius ``r_s`` circles).
    r_c, r_s : float, keyword-only
        Planning communication range and sensing range.
    obstacles : sequence of Obstacle, keyword-only
        Circles to stay out of.
    parent : int, optional, keyword-only
        The neighbour that asked for help; never named as bottleneck.
    min_step : float, keyword-only
        Smallest approach that counts as a move.

    Examples
    --------
    A UAV free to go moves straight to its target point:

    >>> tpub_step((0.0, 0.0), (50.0, 0.0), {1: (-30.0, 0.0)}, {}, r_c=70.0, r_s=50.0)
    Move(destination=(40.0, 0.0))

    Held back by a neighbour at full range, it asks that neighbour for help:

    >>> tpub_step((0.0, 0.0), (50.0, 0.0), {1: (-70.0, 0.0)}, {}, r_c=70.0, r_s=50.0)
    AskHelp(uav=1)

    Held back by a target it covers, it lets the target go:

    >>> tpub_step((0.0, 0.0), (50.0, 0.0), {}, {9: (-50.0, 0.0)}, r_c=70.0, r_s=50.0)
    DropTarget(target=9)
    """
    disks = [Disk(p[0], p[1], r_c, ("uav", v)) for v, p in neighbors.items()]
    disks += [Disk(p[0], p[1], r_s, ("target", t)) for t, p in covered.items()]
    disks += [Disk(o.x, o.y, o.r, ("obstacle", i)) for i, o in enumerate(obstacles)]
    found = nearest_point(target_point, disks, current=position)
    if found is None:
        return Stuck("movable area is empty")
    here = math.hypot(target_point[0] - position[0], target_point[1] - position[1])
    there = math.hypot(target_point[0] - found.point[0], target_point[1] - found.point[1])
    if there < here - min_step:
        return Move(found.point)
    centers: dict[tuple[str, int], Point] = {}
    for kind, ident in found.sources:
        if kind == "uav":
            centers[(kind, ident)] = neighbors[ident]
        elif kind == "target":
            centers[(kind, ident)] = covered[ident]
    exclude = [("uav", parent)] if parent is not None else []
    b = bottleneck(found.point, target_point, centers, exclude=exclude)
    if b is None:
        if here <= min_step:
            return Stuck("already at its target point")
        return Stuck(f"blocked by {sorted(found.sources)} with nobody to ask")
    return DropTarget(b[1]) if b[0] == "target" else AskHelp(b[1])


@dataclass(frozen=True, slots=True)
class TP3Result:
    """Destinations from TP3, the targets each UAV let go, and the number of TPUB steps."""

    destinations: dict[int, Point]
    dropped: dict[int, tuple[int, ...]] = field(default_factory=dict)
    steps: int = 0


def default_max_steps(n_uavs: int) -> int:
    """The default TPUB step cap: generous, linear in the swarm size."""
    return 20_000 + 2_000 * n_uavs


@dataclass(slots=True)
class _Frame:
    uav: int
    aim: int | None  # whose destination this UAV approaches; None means τ_new
    parent: int | None  # who asked it for help; None for the root
    mark: int  # progress counter when the request was made


def tp3(
    topology: Topology,
    positions: Mapping[int, Point],
    tau_new: Point,
    root: int,
    covered: Mapping[int, Mapping[int, Point]],
    *,
    r_c: float,
    r_s: float,
    obstacles: Sequence[Obstacle] = (),
    margin: float = 0.0,
    max_steps: int | None = None,
    min_step: float = MIN_STEP,
) -> TP3Result:
    """TP3 (Alg. 1): destinations where ``root`` covers ``tau_new`` and every edge holds.

    Parameters
    ----------
    topology : Topology
        Ẽ.
    positions : mapping of int to Point
        Initial positions (current destinations) of every UAV; every edge must
        be within ``r_c`` here.
    tau_new : Point
        The new target.
    root : int
        The UAV in charge of it (from KMA).
    covered : mapping of int to mapping of int to Point
        Each UAV's covered existing targets (η), which it keeps unless it must
        let one go.
    r_c, r_s : float, keyword-only
        Communication and sensing ranges in metres.
    obstacles : sequence of Obstacle, keyword-only
    margin : float, keyword-only
        Plan with ``r_c - margin``: every edge TP3 touches ends that short.
    max_steps : int, optional, keyword-only
        TPUB step cap (default :func:`default_max_steps`).
    min_step : float, keyword-only

    Raises
    ------
    InfeasibleError
        If ``positions`` already break an edge, or ``root`` is unknown.
    TerminationError
        If the root cannot reach τ_new (blocked, no progress, step cap).

    Examples
    --------
    Two UAVs 70 m apart; the root (1) must reach a target 230 m further east.
    It asks its neighbour for help, which also heads for the target; they leapfrog
    until the root's area contains the target, and the root goes onto it:

    >>> t = Topology([0, 1], [(0, 1)])
    >>> r = tp3(t, {0: (0.0, 0.0), 1: (70.0, 0.0)}, (300.0, 0.0), 1, {}, r_c=70.0, r_s=50.0)
    >>> r.destinations
    {0: (280.0, 0.0), 1: (300.0, 0.0)}
    >>> tp3(t, {0: (0.0, 0.0), 1: (70.0, 0.0)}, (80.0, 0.0), 1, {}, r_c=70.0, r_s=50.0).steps
    0
    """
    if root not in topology:
        raise InfeasibleError(f"root {root} is not in the topology")
    topology.require_feasible(positions, r_c)
    r_plan = r_c - margin
    if r_plan <= 0:
        raise InfeasibleError(f"margin {margin} leaves no range out of r_c = {r_c}")
    dest: dict[int, Point] = {u: (float(p[0]), float(p[1])) for u, p in positions.items()}
    cov: dict[int, dict[int, Point]] = {u: dict(covered.get(u, {})) for u in topology.ids}
    dropped: dict[int, list[int]] = {}
    cap = default_max_steps(len(topology)) if max_steps is None else max_steps
    steps = 0
    progress = 0
    stack = [_Frame(root, None, None, 0)]
    stalled = False

    def fail(why: str) -> TerminationError:
        d = math.hypot(tau_new[0] - dest[root][0], tau_new[1] - dest[root][1])
        return TerminationError(
            f"TP3 gave up after {steps} steps: {why}; root {root} at "
            f"({dest[root][0]:.2f}, {dest[root][1]:.2f}) is {d:.2f} m from the target "
            f"({tau_new[0]:.2f}, {tau_new[1]:.2f}), r_s = {r_s:g}, {len(topology)} UAVs"
        )

    why_stuck = ""
    while stack:
        f = stack[-1]
        if stalled:
            # f's helper changed nothing, so retrying would ask it again for nothing.
            stalled = False
            if f.uav == root:
                raise fail(f"no UAV below the root could make progress ({why_stuck})")
            stack.pop()
            stalled = progress == f.mark
            continue
        p = dest[f.uav]
        if f.uav == root and math.hypot(tau_new[0] - p[0], tau_new[1] - p[1]) <= r_s:
            break  # Alg. 1 line 5
        steps += 1
        if steps > cap:
            raise fail(f"step cap {cap} reached")
        aim = tau_new if f.aim is None else dest[f.aim]
        step = tpub_step(
            p,
            aim,
            {v: dest[v] for v in topology.neighbors(f.uav)},
            cov[f.uav],
            r_c=r_plan,
            r_s=r_s,
            obstacles=obstacles,
            parent=f.parent,
            min_step=min_step,
        )
        if isinstance(step, Move):
            dest[f.uav] = step.destination
            progress += 1
            if f.uav != root:
                stack.pop()  # reply to the parent, which retries (line 24)
        elif isinstance(step, DropTarget):
            del cov[f.uav][step.target]
            dropped.setdefault(f.uav, []).append(step.target)
            progress += 1
        elif isinstance(step, AskHelp):
            # The helper approaches what this UAV's parent stands at (Lemma 6.3).
            stack.append(_Frame(step.uav, f.parent, f.uav, progress))
        else:
            why_stuck = f"UAV {f.uav}: {step.reason}"
            if f.uav == root:
                raise fail(why_stuck)
            stack.pop()
            stalled = progress == f.mark
    return TP3Result(dest, {u: tuple(v) for u, v in dropped.items()}, steps)

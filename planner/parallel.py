"""Planning one target (KMA + TP3), and parallel coverage of midway targets (Alg. 4).

:func:`plan_target` is what the swarm does when a target reaches it: elect the
root (KMA, or a root given by the caller, e.g. a random one for RAND-fixed)
and run TP3 from the current destinations.

:func:`fold_midway` is one pass of Alg. 4's loop: a target that appears while
the swarm flies is planned from the *destinations* of the running plan, and the
new destinations are adopted only if every target the running plan is meant to
cover stays within ``r_s`` of some UAV (Alg. 4 line 7 says ``r_c``; coverage is
``r_s``: see ``docs/interpretations.md``). Otherwise the target waits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from planner.errors import TerminationError
from planner.geometry import Point
from planner.kma import anchors, coverage, elect_root
from planner.topology import Topology
from planner.tp3 import Obstacle, TP3Result, tp3

__all__ = ["Fold", "TargetPlan", "fold_midway", "plan_target"]


@dataclass(frozen=True, slots=True)
class TargetPlan:
    """The root chosen for a target and TP3's result."""

    root: int
    result: TP3Result


def plan_target(
    topology: Topology,
    positions: Mapping[int, Point],
    tau: Point,
    existing: Mapping[int, Point],
    *,
    r_c: float,
    r_s: float,
    obstacles: Sequence[Obstacle] = (),
    margin: float = 0.0,
    root: int | None = None,
    max_steps: int | None = None,
) -> TargetPlan:
    """KMA (unless ``root`` is given) then TP3 for the new target ``tau``.

    ``existing`` are the targets that appeared before ``tau``; each UAV keeps
    those it covers at ``positions`` unless TP3 makes it let one go.

    Examples
    --------
    >>> t = Topology([0, 1], [(0, 1)])
    >>> plan = plan_target(t, {0: (0.0, 0.0), 1: (70.0, 0.0)}, (0.0, 90.0), {}, r_c=70.0, r_s=50.0)
    >>> plan.root, [round(c, 2) for c in plan.result.destinations[0]]
    (0, [27.02, 55.25])
    """
    covered = coverage(positions, existing, r_s)
    if root is None:
        root = elect_root(topology, positions, anchors(covered), tau, r_s=r_s, r_c=r_c)
    result = tp3(
        topology,
        positions,
        tau,
        root,
        covered,
        r_c=r_c,
        r_s=r_s,
        obstacles=obstacles,
        margin=margin,
        max_steps=max_steps,
    )
    return TargetPlan(root, result)


@dataclass(frozen=True, slots=True)
class Fold:
    """Whether a midway target joins the running plan, and with which destinations.

    ``plan`` is None when TP3 itself gave up (``reason`` says why).
    """

    accepted: bool
    plan: TargetPlan | None
    reason: str = ""


def fold_midway(
    topology: Topology,
    destinations: Mapping[int, Point],
    plan_targets: Mapping[int, Point],
    tau_mid: Point,
    existing: Mapping[int, Point],
    *,
    r_c: float,
    r_s: float,
    obstacles: Sequence[Obstacle] = (),
    margin: float = 0.0,
    root: int | None = None,
    max_steps: int | None = None,
) -> Fold:
    """One midway target through Alg. 4 (lines 3-14).

    Parameters
    ----------
    destinations : mapping of int to Point
        P_U^d, the running plan's destinations.
    plan_targets : mapping of int to Point
        τ_U^d, the targets the running plan covers.
    tau_mid : Point
        The midway target.
    existing : mapping of int to Point
        All targets that appeared before ``tau_mid``.

    Examples
    --------
    >>> t = Topology([0, 1], [(0, 1)])
    >>> dest = {0: (0.0, 0.0), 1: (70.0, 0.0)}
    >>> fold_midway(t, dest, {5: (0.0, 0.0)}, (120.0, 0.0), {5: (0.0, 0.0)},
    ...             r_c=70.0, r_s=50.0).accepted
    True
    >>> fold_midway(t, dest, {5: (0.0, 0.0)}, (300.0, 0.0), {5: (0.0, 0.0)},
    ...             r_c=70.0, r_s=50.0).reason
    'target 5 would no longer be covered'
    """
    try:
        plan = plan_target(
            topology,
            destinations,
            tau_mid,
            existing,
            r_c=r_c,
            r_s=r_s,
            obstacles=obstacles,
            margin=margin,
            root=root,
            max_steps=max_steps,
        )
    except TerminationError as e:
        return Fold(False, None, str(e))
    new = plan.result.destinations
    for tid, tp in plan_targets.items():
        if not any(math.hypot(tp[0] - p[0], tp[1] - p[1]) <= r_s for p in new.values()):
            return Fold(False, plan, f"target {tid} would no longer be covered")
    return Fold(True, plan)

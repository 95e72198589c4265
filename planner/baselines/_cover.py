"""Helpers the deployment baselines share: the result type, candidate sensing centres, counts."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.errors import InfeasibleError
from planner.geometry import Point

__all__ = ["Deployment", "candidate_centres", "covered_ids", "target_array"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Deployment:
    """Where a deployment baseline puts every UAV and which targets it then covers.

    Attributes
    ----------
    positions : dict of int to Point
        One position per UAV id.
    covered : frozenset of int
        Ids of the targets within ``r_s`` of some UAV there.
    """

    positions: dict[int, Point]
    covered: frozenset[int]


def target_array(targets: Mapping[int, Point]) -> tuple[list[int], FloatArray]:
    """Target ids and an ``(n, 2)`` array of their positions, refusing NaN."""
    tids = list(targets)
    T = np.array([targets[t] for t in tids], dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(T)):
        raise InfeasibleError("a target position is not finite")
    return tids, T


def covered_ids(
    positions: Mapping[int, Point], targets: Mapping[int, Point], r_s: float
) -> frozenset[int]:
    """Ids of the targets within ``r_s`` of some position.

    Examples
    --------
    >>> sorted(covered_ids({0: (0.0, 0.0)}, {1: (50.0, 0.0), 2: (50.1, 0.0)}, 50.0))
    [1]
    >>> covered_ids({}, {1: (0.0, 0.0)}, 50.0)
    frozenset()
    """
    return frozenset(
        t
        for t, p in targets.items()
        if any(math.hypot(p[0] - q[0], p[1] - q[1]) <= r_s for q in positions.values())
    )


def candidate_centres(T: FloatArray, r_s: float) -> FloatArray:
    """Sensing centres worth trying: every target, and the midpoint of every pair within ``2 r_s``.

    A disk of radius ``r_s`` that covers a set of targets can be slid until two
    of them lie on its rim (or one at its centre); targets and pair midpoints
    are the cheap part of that candidate family.

    Examples
    --------
    >>> candidate_centres(np.array([[0.0, 0.0], [60.0, 0.0], [500.0, 0.0]]), 50.0).tolist()
    [[0.0, 0.0], [60.0, 0.0], [500.0, 0.0], [30.0, 0.0]]
    >>> candidate_centres(np.zeros((0, 2)), 50.0).shape
    (0, 2)
    """
    if len(T) < 2:
        return T.copy()
    D = np.hypot(T[:, None, 0] - T[None, :, 0], T[:, None, 1] - T[None, :, 1])
    i, j = np.nonzero(np.triu(2 * r_s >= D, k=1))
    return np.vstack([T, (T[i] + T[j]) / 2])

"""EXP, the expectation baseline of §7.3 (item 6): a static swarm's coverage, in expectation.

The paper: "any two UAVs are non-overlapping if they are not required to be
connected following the communication topology, the distance between two
UAVs for each edge in the communication topology is the maximum, i.e., r_c,
and the probability that a target is covered by the swarm equals to the ratio
of the whole sensing area of UAVs to the whole sampling area." The swarm's
sensing area is then ``K π r_s²`` less one lens (two ``r_s`` disks ``r_c``
apart) per edge of Ẽ, and the expected number of covered targets is ``n``
times its ratio to the sampling area (capped at 1).
"""

from __future__ import annotations

import math

from planner.topology import Topology

__all__ = ["expected_coverage", "lens_area"]


def lens_area(r: float, d: float) -> float:
    """Area shared by two disks of radius ``r`` whose centres are ``d`` apart.

    Examples
    --------
    >>> round(lens_area(50.0, 70.0), 1), lens_area(50.0, 100.0), round(lens_area(1.0, 0.0), 4)
    (1477.5, 0.0, 3.1416)
    """
    if d >= 2 * r:
        return 0.0
    return 2 * r * r * math.acos(d / (2 * r)) - (d / 2) * math.sqrt(4 * r * r - d * d)


def expected_coverage(
    topology: Topology, n_targets: int, *, r_s: float, r_c: float, area_m2: float
) -> float:
    """Expected targets covered by the swarm of ``topology``, spread as EXP assumes.

    Examples
    --------
    >>> t = Topology([0, 1, 2], [(0, 1), (1, 2)])
    >>> round(expected_coverage(t, 50, r_s=50.0, r_c=70.0, area_m2=1e6), 3)
    1.03
    >>> expected_coverage(Topology([], []), 50, r_s=50.0, r_c=70.0, area_m2=1e6)
    0.0
    """
    k = len(topology)
    sensed = k * math.pi * r_s * r_s - len(topology.edges) * lens_area(r_s, r_c)
    return n_targets * min(1.0, sensed / area_m2)

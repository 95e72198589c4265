"""The safety monitor: are this UAV's Ẽ edges, as the autopilots report them, within range?

Pure: it takes positions, times and the neighbours to watch (the topology in
force changes with the swarm's decisions), and returns the edges past the guard band
``r_c - guard_m``. A neighbour whose report is older than ``stale_s`` is not
judged (its silence is the liveliness layer's business). Each edge alarms at
most once per ``repeat_s`` while it stays long.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from planner import Point

__all__ = ["SafetyMonitor"]


class SafetyMonitor:
    """Watches the edges of one UAV."""

    def __init__(
        self,
        *,
        r_c: float,
        guard_m: float,
        stale_s: float = 1.0,
        repeat_s: float = 1.0,
    ) -> None:
        self.limit = r_c - guard_m
        self.stale_s = stale_s
        self.repeat_s = repeat_s
        self._last_alarm: dict[int, float] = {}

    def check(
        self,
        own: Point,
        reports: Mapping[int, tuple[Point, float]],
        now: float,
        neighbors: Iterable[int],
    ) -> list[tuple[int, float]]:
        """Edges to ``neighbors`` to alarm on now, as ``(neighbour, length)``.

        Examples
        --------
        >>> m = SafetyMonitor(r_c=70.0, guard_m=1.0)
        >>> m.check((0.0, 0.0), {1: ((69.5, 0.0), 10.0), 2: ((0.0, 10.0), 10.0)}, 10.0, [1, 2])
        [(1, 69.5)]
        >>> m.check((0.0, 0.0), {1: ((69.5, 0.0), 10.2)}, 10.2, [1])  # already alarmed
        []
        >>> m.check((0.0, 0.0), {1: ((90.0, 0.0), 1.0)}, 12.0, [1])  # stale report
        []
        >>> m.check((0.0, 0.0), {3: ((90.0, 0.0), 12.0)}, 12.0, [])  # not an edge (any more)
        []
        """
        out = []
        for v in neighbors:
            rep = reports.get(v)
            if rep is None or now - rep[1] > self.stale_s:
                continue
            d = math.dist(own, rep[0])
            if d > self.limit and now - self._last_alarm.get(v, -math.inf) >= self.repeat_s:
                self._last_alarm[v] = now
                out.append((v, d))
        return out

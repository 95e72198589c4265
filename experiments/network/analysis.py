"""Readings of one run's routing tables (Fig. 18) and the tables of results (Fig. 15).

Every ``snapshot_s`` the simulator prints each node's table; the positions at
that instant come from the waypoints ns-3 flew. Per valid entry
``(node, destination) -> next hop`` we take the node-to-next-hop distance:
the link a packet to that destination would cross first. Routes are traced
centrally through the tables (:func:`~experiments.network.motion.trace_route`)
as the paper does: a loop is a cyclic route, a node on the way without an
entry is a missing route. OLSR and static are checked for every ordered pair;
AODV, being on demand, only for pairs present in at least one of the two
endpoints' tables (our reading of "UAV pairs that exist in at least one of the
UAV routing tables").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from experiments.network.motion import Waypoint, position_at, trace_route

__all__ = ["BIN_M", "TableStats", "summarize", "table_stats"]

BIN_M = 5.0
"""Width of the next-hop distance histogram bins."""

THRESHOLDS_M = (80.0, 90.0, 100.0)
"""Distances where Fig. 10b's loss passes about 1 %, 20 % and 50 % (§7.4)."""


@dataclass(slots=True)
class TableStats:
    """Next-hop distances and route outcomes over one run's snapshots."""

    entries: int = 0
    distance_sum_m: float = 0.0
    max_distance_m: float = 0.0
    beyond: dict[float, int] = field(default_factory=lambda: dict.fromkeys(THRESHOLDS_M, 0))
    histogram: dict[int, int] = field(default_factory=dict)
    """Entry count per bin index ``floor(d / BIN_M)``."""
    checked: int = 0
    cyclic: int = 0
    missing: int = 0

    def add_distance(self, d: float) -> None:
        """Count one entry whose next hop is ``d`` metres away."""
        self.entries += 1
        self.distance_sum_m += d
        self.max_distance_m = max(self.max_distance_m, d)
        for t in THRESHOLDS_M:
            if d > t:
                self.beyond[t] += 1
        b = int(d // BIN_M)
        self.histogram[b] = self.histogram.get(b, 0) + 1


def table_stats(
    snapshots: Sequence[tuple[float, Mapping[int, Mapping[int, int]]]],
    waypoints: Mapping[int, Sequence[Waypoint]],
    *,
    on_demand: bool,
) -> TableStats:
    """Distances of next hops and shares of cyclic/missing routes over all ``snapshots``.

    Examples
    --------
    >>> wp = {0: [(0.0, 0.0, 0.0)], 1: [(0.0, 60.0, 0.0)], 2: [(0.0, 120.0, 0.0)]}
    >>> s = table_stats([(0.0, {0: {1: 1, 2: 2}, 1: {0: 0, 2: 2}, 2: {1: 1, 0: 1}})],
    ...                 wp, on_demand=False)
    >>> s.entries, s.max_distance_m, s.beyond[100.0], s.checked, s.missing
    (6, 120.0, 1, 6, 0)
    >>> table_stats([], wp, on_demand=True).entries
    0
    """
    st = TableStats()
    ids = sorted(waypoints)
    for t, tables in snapshots:
        pos = {u: position_at(waypoints[u], t) for u in ids}
        for u, table in tables.items():
            for hop in table.values():
                st.add_distance(math.dist(pos[u], pos[hop]))
        for s in ids:
            for d in ids:
                if s == d:
                    continue
                if on_demand and d not in tables.get(s, {}) and s not in tables.get(d, {}):
                    continue
                st.checked += 1
                status, _ = trace_route(tables, s, d)
                st.cyclic += status == "cyclic"
                st.missing += status == "missing"
    return st


def summarize(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Per group of ``keys``: run count, loss, delay, hops, and the pooled Fig. 18 readings.

    Loss is the mean of the runs' loss ratios and delay the mean of their mean
    delays, so each run weighs the same whatever its packet count. Table
    readings are pooled over all entries (distances, shares beyond 80/90/100 m)
    and all checked routes (cyclic and missing shares).

    Examples
    --------
    >>> row = {"loss": 0.2, "delay_ms": 10.0, "mean_hops": 2.0, "entries": 4,
    ...        "mean_next_hop_m": 50.0, "max_next_hop_m": 60.0, "beyond_80m": 0,
    ...        "beyond_90m": 0, "beyond_100m": 0, "routes_checked": 4, "cyclic": 1,
    ...        "missing": 0}
    >>> s = summarize([{**row, "p": "a"}, {**row, "p": "a", "loss": 0.4, "cyclic": 0}], ["p"])
    >>> s[0]["runs"], s[0]["loss"], s[0]["cyclic"], s[0]["mean_next_hop_m"]
    (2, 0.3, 0.125, 50.0)
    >>> summarize([], ["p"])
    []
    """
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for g, rs in groups.items():
        entries = sum(int(r["entries"]) for r in rs) or 1
        checked = sum(int(r["routes_checked"]) for r in rs) or 1
        out.append(
            {
                **dict(zip(keys, g, strict=True)),
                "runs": len(rs),
                "loss": _mean(rs, "loss"),
                "delay_ms": _mean(rs, "delay_ms"),
                "mean_hops": _mean(rs, "mean_hops"),
                "mean_next_hop_m": round(
                    sum(float(r["mean_next_hop_m"]) * int(r["entries"]) for r in rs if r["entries"])
                    / entries,
                    3,
                ),
                "max_next_hop_m": round(max(float(r["max_next_hop_m"]) for r in rs), 3),
                **{
                    f"beyond_{int(t)}m": round(
                        sum(int(r[f"beyond_{int(t)}m"]) for r in rs) / entries, 6
                    )
                    for t in THRESHOLDS_M
                },
                "cyclic": round(sum(int(r["cyclic"]) for r in rs) / checked, 6),
                "missing": round(sum(int(r["missing"]) for r in rs) / checked, 6),
            }
        )
    return out


def _mean(rows: Sequence[Mapping[str, Any]], key: str) -> float:
    vals = [float(r[key]) for r in rows if not math.isnan(float(r[key]))]
    return round(float(np.mean(vals)), 6) if vals else math.nan

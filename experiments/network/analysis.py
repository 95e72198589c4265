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
UAV routing tables"). The stricter reading, pairs whose *source* has an entry,
is counted too (``*_at_source``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from experiments.network.motion import Waypoint, position_at, trace_route

__all__ = ["BIN_M", "PAPER", "TableStats", "compare", "summarize", "table_stats"]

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
    checked_at_source: int = 0
    """Routes whose source has an entry for the destination (the stricter reading for AODV)."""
    cyclic_at_source: int = 0
    missing_at_source: int = 0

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
    >>> s.checked_at_source
    6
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
                if d in tables.get(s, {}):
                    st.checked_at_source += 1
                    st.cyclic_at_source += status == "cyclic"
                    st.missing_at_source += status == "missing"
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


PAPER: dict[str, float] = {
    "loss TPMP-recfg[STATIC], all sizes (%)": 30.0825,
    "loss TPMP-fixed[STATIC], all sizes (%)": 34.2925,
    "loss cut by TPMP-recfg[STATIC] vs the best dynamic (%)": 51.91,
    "loss cut by TPMP-recfg[STATIC] vs the worst dynamic (%)": 62.071,
    "delay TPMP-recfg[STATIC], K=25 (ms)": 50.528,
    "delay TPMP-fixed[STATIC], K=25 (ms)": 28.874,
    "delay cut by TPMP-fixed[STATIC] vs the best dynamic, K=25 (%)": 68.177,
    "delay cut by TPMP-fixed[STATIC] vs the worst dynamic, K=25 (%)": 89.571,
    "delay TPMP-fixed[STATIC], all sizes (ms)": 74.887,
    "delay cut by TPMP-fixed[STATIC] vs the best dynamic (%)": 42.856,
    "delay cut by TPMP-fixed[STATIC] vs the worst dynamic (%)": 78.495,
    "longest next hop, STATIC (m)": 71.0,
    "mean next hop, STATIC (m)": 53.265,
    "mean next hop, OLSR (m)": 80.456,
    "mean next hop, AODV (m)": 98.672,
    "entries beyond 80 m, least OLSR method (%)": 47.920,
    "entries beyond 90 m, least OLSR method (%)": 44.001,
    "entries beyond 100 m, least OLSR method (%)": 39.740,
    "entries beyond 80 m, least AODV method (%)": 35.511,
    "entries beyond 90 m, least AODV method (%)": 31.416,
    "entries beyond 100 m, least AODV method (%)": 27.612,
    "cyclic routes, least OLSR method (%)": 3.593,
    "missing routes, least OLSR method (%)": 26.082,
    "cyclic routes, least AODV method (%)": 1.658,
    "missing routes, least AODV method (%)": 0.044,
}
"""The paper's §7.4 numbers (text of Figs. 15 and 18); 71 m is its "strictly less than 71 m"."""


def compare(
    summary: Sequence[Mapping[str, Any]],
    overall: Sequence[Mapping[str, Any]],
    by_protocol: Sequence[Mapping[str, Any]],
) -> list[dict[str, Any]]:
    """Our value beside each of :data:`PAPER`'s, from the per-size/all-size/per-protocol summaries.

    A "cut" is ``1 - static / dynamic``; "best" and "worst" dynamic are the
    motion[OLSR|AODV] methods with the lowest and highest value. Quantities
    whose methods were not run are NaN.

    Examples
    --------
    >>> compare([], [], [])[0]["ours"]
    nan
    """

    def pick(rows: Sequence[Mapping[str, Any]], motion: str, protocol: str, key: str) -> float:
        for r in rows:
            if r["motion"] == motion and r["protocol"] == protocol:
                return float(r[key])
        return math.nan

    def dynamic(rows: Sequence[Mapping[str, Any]], key: str) -> list[float]:
        return [float(r[key]) for r in rows if r["protocol"] != "static"]

    def cut(ours: float, others: list[float], best: bool) -> float:
        if not others or math.isnan(ours):
            return math.nan
        ref = min(others) if best else max(others)
        return 100.0 * (1.0 - ours / ref)

    k25 = [r for r in summary if r["size"] == 25]
    per_proto = {r["protocol"]: r for r in by_protocol}

    def least(protocol: str, key: str) -> float:
        vals = [100.0 * float(r[key]) for r in overall if r["protocol"] == protocol]
        return min(vals) if vals else math.nan

    def proto(protocol: str, key: str) -> float:
        return float(per_proto[protocol][key]) if protocol in per_proto else math.nan

    rl = pick(overall, "tpmp-recfg", "static", "loss")
    fd25 = pick(k25, "tpmp-fixed", "static", "delay_ms")
    fd = pick(overall, "tpmp-fixed", "static", "delay_ms")
    ours = [
        100.0 * rl,
        100.0 * pick(overall, "tpmp-fixed", "static", "loss"),
        cut(rl, dynamic(overall, "loss"), best=True),
        cut(rl, dynamic(overall, "loss"), best=False),
        pick(k25, "tpmp-recfg", "static", "delay_ms"),
        fd25,
        cut(fd25, dynamic(k25, "delay_ms"), best=True),
        cut(fd25, dynamic(k25, "delay_ms"), best=False),
        fd,
        cut(fd, dynamic(overall, "delay_ms"), best=True),
        cut(fd, dynamic(overall, "delay_ms"), best=False),
        proto("static", "max_next_hop_m"),
        proto("static", "mean_next_hop_m"),
        proto("olsr", "mean_next_hop_m"),
        proto("aodv", "mean_next_hop_m"),
        *(least(p, f"beyond_{d}m") for p in ("olsr", "aodv") for d in (80, 90, 100)),
        least("olsr", "cyclic"),
        least("olsr", "missing"),
        least("aodv", "cyclic"),
        least("aodv", "missing"),
    ]
    return [
        {"quantity": q, "paper": p, "ours": round(o, 3) if not math.isnan(o) else math.nan}
        for (q, p), o in zip(PAPER.items(), ours, strict=True)
    ]

"""Plot a recording: trajectories, Ẽ and targets on a map; coverage and edge lengths over time.

Both coverages are drawn: the coordinator's phase-end ``covered`` (the
targets' colour, the blue step) and the first ``in_view`` report of each
target (a ring where the reporting UAV was, joined to its target, and the
cyan step).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from agent.messages import InView, State, TargetStatus
from gcs.record import read
from gcs.session import GcsError, SwarmInfo
from gcs.view import TopologyTimeline

__all__ = ["plot"]


def plot(
    recording: str | Path, info: SwarmInfo, out: str | Path, *, moments: int = 3
) -> dict[str, float]:
    """Draw ``recording`` into ``out`` (PNG); returns a few figures it computed."""
    tracks: dict[int, list[tuple[float, float, float]]] = {u: [] for u in info.uavs}
    truth = False
    covered: dict[int, tuple[float, float, float]] = {}
    seen: dict[int, InView] = {}
    targets: dict[int, tuple[float, float]] = {}
    timeline = TopologyTimeline(info.edges)
    for t, key, msg in read(recording):
        if msg is not None and key != "truth":
            timeline.add(msg)
        if key == "truth":
            if not truth:
                tracks = {u: [] for u in info.uavs}
                truth = True
            tracks.setdefault(int(msg["uav"]), []).append((t, float(msg["x"]), float(msg["y"])))
        elif isinstance(msg, State) and not truth:
            tracks.setdefault(msg.uav, []).append((t, msg.x, msg.y))
        elif isinstance(msg, InView) and msg.uav in info.uavs:
            if msg.target_id not in seen or msg.t < seen[msg.target_id].t:
                seen[msg.target_id] = msg
        elif isinstance(msg, TargetStatus) and msg.target_id is not None:
            targets[msg.target_id] = (msg.x, msg.y)
            if msg.status == "covered":
                covered.setdefault(msg.target_id, (t, msg.x, msg.y))
    samples = sorted((t, u, x, y) for u, tr in tracks.items() for t, x, y in tr)
    if not samples:
        raise GcsError(f"{recording}: no positions recorded")
    t0 = samples[0][0]
    latest: dict[int, tuple[float, float]] = {}
    edge_t, edge_len = [], []
    snaps: list[tuple[float, dict[int, tuple[float, float]], list[tuple[int, int]]]] = []
    marks = [
        samples[0][0] + i * (samples[-1][0] - samples[0][0]) / max(1, moments - 1)
        for i in range(moments)
    ]
    for t, u, x, y in samples:
        latest[u] = (x, y)
        edges = timeline.edges_at(t)
        if all(a in latest and b in latest for e in edges for a, b in [e]):
            edge_t.append(t - t0)
            edge_len.append(max((math.dist(latest[a], latest[b]) for a, b in edges), default=0.0))
            while marks and t >= marks[0]:
                marks.pop(0)
                snaps.append((t - t0, dict(latest), edges))

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(15, 6.5), gridspec_kw={"width_ratios": [1.1, 1]})
    for tr in tracks.values():
        if tr:
            ax.plot([p[1] for p in tr], [p[2] for p in tr], lw=0.8, alpha=0.8)
    styles = ["-", "--", ":"]
    for i, (ts, pos, edges) in enumerate(snaps):
        for a, b in edges:
            ax.plot(*zip(pos[a], pos[b], strict=True), "k", ls=styles[i % 3], lw=0.9, alpha=0.6)
        ax.scatter(
            [p[0] for p in pos.values()], [p[1] for p in pos.values()], s=12, c="k", zorder=3
        )
        ax.plot([], [], "k", ls=styles[i % 3], label=f"Ẽ at t = {ts:.0f} s")
    if targets:
        ct = [covered[k][0] - t0 if k in covered else math.nan for k in targets]
        xs = [p[0] for p in targets.values()]
        ys = [p[1] for p in targets.values()]
        sc = ax.scatter(xs, ys, c=ct, cmap="viridis", marker="*", s=140, edgecolor="k", zorder=4)
        fig.colorbar(sc, ax=ax, label="covered at (s)")
        rings = [k for k in targets if k in seen]
        for k in rings:
            ax.plot(
                [seen[k].x, targets[k][0]], [seen[k].y, targets[k][1]], c="#0ea5e9", lw=0.7, ls=":"
            )
        if rings:
            ax.scatter(
                [seen[k].x for k in rings],
                [seen[k].y for k in rings],
                marker="o",
                facecolors="none",
                edgecolors="#0ea5e9",
                s=60,
                lw=1.4,
                label="first in view (UAV there)",
                zorder=5,
            )
        missed = [k for k in targets if k not in covered]
        if missed:
            ax.scatter(
                [targets[k][0] for k in missed],
                [targets[k][1] for k in missed],
                marker="x",
                c="r",
                s=80,
                label="not covered",
                zorder=5,
            )
    area = [*info.area, info.area[0]]
    ax.plot([p[0] for p in area], [p[1] for p in area], color="0.6", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"swarm {info.name}: trajectories ({'ground truth' if truth else 'reported'})")
    ax.legend(loc="upper left", fontsize=8)

    times = sorted(c[0] - t0 for c in covered.values())
    ax2.step(
        [0.0, *times], list(range(len(times) + 1)), where="post", color="tab:blue", label="covered"
    )
    view_times = sorted(m.t - t0 for k, m in seen.items() if k in targets)
    ax2.step(
        [0.0, *view_times],
        list(range(len(view_times) + 1)),
        where="post",
        color="#0ea5e9",
        ls="--",
        label="in view",
    )
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("targets covered", color="tab:blue")
    ax3 = ax2.twinx()
    ax3.plot(edge_t, edge_len, color="tab:red", lw=0.8)
    ax3.axhline(info.r_c, color="tab:red", ls="--", lw=1)
    ax3.text(
        edge_t[-1] if edge_t else 0, info.r_c, " r_c", color="tab:red", va="bottom", ha="right"
    )
    ax3.set_ylabel("longest Ẽ edge (m)", color="tab:red")
    ax3.set_ylim(0, info.r_c * 1.15)
    ax2.set_title("coverage and the longest edge over time")
    fig.tight_layout()
    try:
        fig.savefig(out, dpi=110)
    except OSError as e:
        raise GcsError(f"{out}: cannot write: {e.strerror}") from None
    plt.close(fig)
    return {
        "longest_edge": max(edge_len, default=0.0),
        "covered": float(len(covered)),
        "in_view": float(len([k for k in seen if k in targets])),
    }

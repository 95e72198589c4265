"""PNG figures of the network experiment, styled after the paper's Figs. 10b, 15, 16-17, 18."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "LABELS",
    "method_label",
    "plot_calibration",
    "plot_distances",
    "plot_network",
    "plot_sweep",
]

LABELS = {
    "tpmp-fixed": "TPMP-fixed",
    "tpmp-recfg": "TPMP-recfg",
    "stba": "STBA",
    "rand-fixed": "RAND-fixed",
}
"""Paper-style names of the motion sources."""


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def method_label(motion: str, protocol: str) -> str:
    """The paper's "motion[PROTOCOL]" label, e.g. ``TPMP-fixed[STATIC]``."""
    return f"{LABELS.get(motion, motion)}[{protocol.upper()}]"


def plot_calibration(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Fig. 10b: loss ratio of one link against its length."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot([r["distance_m"] for r in rows], [100 * r["loss"] for r in rows], lw=1.2)
    for d in (70, 80, 90, 100):
        ax.axvline(d, color="grey", lw=0.6, ls=":")
    ax.set_xlabel("distance (m)")
    ax.set_ylabel("packet loss ratio (%)")
    ax.set_title("Calibration: two fixed nodes, 64 B at 3.5 kbps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_network(summary: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Fig. 15: delay and loss per swarm size, one bar per motion[protocol]."""
    plt = _plt()
    sizes = sorted({r["size"] for r in summary})
    methods = sorted({(r["motion"], r["protocol"]) for r in summary})
    by = {(r["size"], r["motion"], r["protocol"]): r for r in summary}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    width = 0.8 / max(1, len(methods))
    for ax, key, scale, ylabel in (
        (axes[0], "delay_ms", 1.0, "end-to-end delay (ms)"),
        (axes[1], "loss", 100.0, "packet loss ratio (%)"),
    ):
        for j, (m, p) in enumerate(methods):
            xs = [i + (j - (len(methods) - 1) / 2) * width for i in range(len(sizes))]
            ys = [scale * by[(k, m, p)][key] if (k, m, p) in by else 0.0 for k in sizes]
            ax.bar(xs, ys, width, label=method_label(m, p))
        ax.set_xticks(range(len(sizes)), [f"K={k}" for k in sizes])
        ax.set_ylabel(ylabel)
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_distances(hist: Mapping[tuple[Any, ...], Mapping[float, int]], path: Path) -> None:
    """Fig. 18: share of table entries per node-to-next-hop distance, sizes pooled per method.

    ``hist`` maps ``(size, motion, protocol, ...)`` to entry counts per bin start (m).
    """
    from experiments.network.analysis import BIN_M

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    pooled: dict[tuple[str, str], dict[float, int]] = {}
    for key, h in hist.items():
        acc = pooled.setdefault((key[1], key[2]), {})
        for b, c in h.items():
            acc[b] = acc.get(b, 0) + c
    for (m, p), h in sorted(pooled.items()):
        total = sum(h.values()) or 1
        bins = sorted(h)
        ax.step(bins, [100 * h[b] / total for b in bins], where="post", label=method_label(m, p))
    ax.axvline(70, color="grey", lw=0.6, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("distance to next hop (m)")
    ax.set_ylabel(f"share of entries per {BIN_M:g} m (%)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_sweep(summary: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Figs. 16-17: delay and loss per channel model and data rate, per protocol (TPMP-fixed)."""
    plt = _plt()
    models = sorted({r["model"] for r in summary})
    rates = sorted({r["rate_kbps"] for r in summary})
    protocols = sorted({r["protocol"] for r in summary})
    by = {(r["model"], r["rate_kbps"], r["protocol"]): r for r in summary}
    fig, axes = plt.subplots(2, len(models), figsize=(3 * len(models), 5.5), squeeze=False)
    for c, model in enumerate(models):
        for row, (key, scale, ylabel) in enumerate(
            (("delay_ms", 1.0, "delay (ms)"), ("loss", 100.0, "loss (%)"))
        ):
            ax = axes[row][c]
            for p in protocols:
                ys = [scale * by[(model, r, p)][key] if (model, r, p) in by else float("nan")
                      for r in rates]  # fmt: skip
                ax.plot(rates, ys, marker="o", label=p.upper())
            ax.set_xscale("log", base=2)
            ax.set_xticks(rates, [f"{r:g}" for r in rates])
            ax.set_xlabel("data rate (kbps)")
            if c == 0:
                ax.set_ylabel(ylabel)
            if row == 0:
                ax.set_title(model)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

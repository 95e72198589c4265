"""Figures in the paper's style: grouped bars per swarm size, and per-round lines (matplotlib)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

HATCHES = ("//", "\\\\", "xx", "..", "--", "++", "oo", "**")
"""One hatch per series, as the paper's black-and-white-safe bars."""


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.family": "serif", "font.size": 9, "hatch.linewidth": 0.6})
    return plt


Panel = tuple[str, str, Mapping[str, Sequence[float]]]
"""A bar panel: its title, its y label and its series (name -> one value per size)."""


def grouped_bars(path: Path, sizes: Sequence[int], panels: Sequence[Panel]) -> None:
    """Panels side by side; in each, a group of hatched bars per swarm size; written to ``path``."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        1, len(panels), figsize=(5.0 * len(panels), 3.0), dpi=120, squeeze=False
    )
    for ax, (title, ylabel, series) in zip(axes[0], panels, strict=True):
        width = 0.8 / max(1, len(series))
        for k, (name, values) in enumerate(series.items()):
            xs = [i + (k - (len(series) - 1) / 2) * width for i in range(len(sizes))]
            ax.bar(
                xs,
                values,
                width,
                label=name,
                hatch=HATCHES[k % len(HATCHES)],
                edgecolor="black",
                linewidth=0.6,
                color=f"C{k}",
                alpha=0.85,
            )
        ax.set_xticks(range(len(sizes)), [f"K = {s}" for s in sizes])
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(axis="y", linestyle=":", linewidth=0.5)
        ax.set_axisbelow(True)
        ax.legend(
            ncol=min(4, len(series)),
            fontsize=7,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.12),
            frameon=False,
        )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def round_lines(
    path: Path,
    panels: Mapping[int, Mapping[str, Sequence[float]]],
    *,
    ylabel: str,
    title: str,
) -> None:
    """One panel per swarm size, one line per series over the rounds; written to ``path``."""
    plt = _pyplot()
    fig, axes = plt.subplots(
        1, len(panels), figsize=(2.6 * len(panels), 2.6), dpi=120, squeeze=False, sharey=True
    )
    markers = "os^Dv<>p"
    for ax, (size, series) in zip(axes[0], panels.items(), strict=True):
        for k, (name, values) in enumerate(series.items()):
            ax.plot(
                range(1, len(values) + 1),
                values,
                label=name,
                marker=markers[k % 8],
                markevery=max(1, len(values) // 8),
                markersize=3,
                linewidth=0.9,
            )
        ax.set_title(f"K = {size}")
        ax.set_xlabel("round")
        ax.grid(linestyle=":", linewidth=0.5)
    axes[0][0].set_ylabel(ylabel)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, ncol=len(labels), fontsize=7, loc="lower center", frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)

"""Run independent jobs on worker processes with a progress bar, and write rows as CSV."""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

J = TypeVar("J")
R = TypeVar("R")


def run_jobs(fn: Callable[[J], R], jobs: Sequence[J], *, workers: int, desc: str) -> list[R]:
    """``[fn(j) for j in jobs]``, in order, on ``workers`` processes (inline for one)."""
    bar = tqdm(total=len(jobs), desc=desc, unit="run", dynamic_ncols=True)
    out: list[R | None] = [None] * len(jobs)
    try:
        if workers <= 1:
            for i, job in enumerate(jobs):
                out[i] = fn(job)
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
                for fut in as_completed(futures):
                    out[futures[fut]] = fut.result()
                    bar.update()
    finally:
        bar.close()
    return [r for r in out if r is not None]


def write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Write dict rows to ``path`` (columns in first-seen order), creating parent folders."""
    rows = list(rows)
    columns: dict[str, None] = {}
    for r in rows:
        columns.update(dict.fromkeys(r))
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        w.writerows(rows)

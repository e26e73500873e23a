"""Running one job per layout, in this process or in a pool of spawned worker processes, with
a progress bar: the shared driver of the offline builders (regions, paths)."""

from __future__ import annotations

import multiprocessing as mp
from typing import Callable, Sequence, TypeVar

J = TypeVar("J")
R = TypeVar("R")


def run_layout_jobs(fn: Callable[[J], R], work: Sequence[J], jobs: int, desc: str, progress: bool = True) -> list[R]:
    """``fn`` over ``work`` (picklable jobs) with ``jobs`` worker processes; results sorted by ``.layout``."""
    from tqdm import tqdm

    results = []
    bar = tqdm(total=len(work), desc=desc, unit="layout", disable=not progress)
    if jobs <= 1:
        for job in work:
            results.append(fn(job))
            bar.update()
    else:
        with mp.get_context("spawn").Pool(min(jobs, len(work))) as pool:
            for r in pool.imap_unordered(fn, work):
                results.append(r)
                bar.update()
    bar.close()
    return sorted(results, key=lambda r: r.layout)

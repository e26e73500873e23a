"""Running one job per layout, in this process, in a pool of spawned worker processes, or on a
Ray cluster, with a progress bar: the shared driver of the offline builders (regions, paths).

Ray is optional (``pip install -e .[ray]``): with ``ray_address`` every job becomes one Ray task
of one CPU. ``"local"`` starts a single-node Ray instance on this machine (what the tests use);
any other value is handed to ``ray.init(address=...)``, e.g. ``"auto"`` on a cluster node or
``"ray://head:10001"``. Every node needs this package installed (the same checkout, or a
``runtime_env``); the jobs write their outputs to the ``--out`` folder, which must be shared
storage on a multi-node cluster.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Callable, Sequence, TypeVar

from mpahrl.errors import EnvironmentSetupError, MpahrlError

J = TypeVar("J")
R = TypeVar("R")


def run_layout_jobs(
    fn: Callable[[J], R], work: Sequence[J], jobs: int, desc: str, progress: bool = True, ray_address: str | None = None
) -> list[R]:
    """``fn`` over ``work`` (picklable jobs) with ``jobs`` worker processes, or as Ray tasks
    when ``ray_address`` is given; results sorted by ``.layout``."""
    return sorted(run_jobs(fn, work, jobs, desc, progress, ray_address, unit="layout"), key=lambda r: r.layout)


def run_jobs(
    fn: Callable[[J], R],
    work: Sequence[J],
    jobs: int,
    desc: str,
    progress: bool = True,
    ray_address: str | None = None,
    unit: str = "job",
) -> list[R]:
    """``fn`` over ``work`` in this process (jobs <= 1), a pool of spawned processes, or as Ray
    tasks of one CPU each; results in the order they finish."""
    from tqdm import tqdm

    results: list[R] = []
    if not work:  # e.g. a resumed run with nothing left to do
        return results
    bar = tqdm(total=len(work), desc=desc, unit=unit, disable=not progress)
    try:
        if ray_address:
            for r in _ray_imap(fn, work, ray_address, jobs):
                results.append(r)
                bar.update()
        elif jobs <= 1:
            for job in work:
                results.append(fn(job))
                bar.update()
        else:
            with mp.get_context("spawn").Pool(min(jobs, len(work))) as pool:
                for r in pool.imap_unordered(fn, work):
                    results.append(r)
                    bar.update()
    finally:
        bar.close()
    return results


def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise EnvironmentSetupError(
            "--ray-address needs Ray, which is an optional extra: install it with `pip install -e .[ray]` "
            "(or `pip install ray`), or leave --ray-address out to use local worker processes (--jobs N)"
        ) from e
    return ray


def _ray_imap(fn: Callable[[J], R], work: Sequence[J], address: str, jobs: int):
    """Yield ``fn(job)`` for every job as the Ray tasks finish (one CPU each)."""
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address == "local":
            ray.init(num_cpus=max(1, jobs), **kwargs)
        else:
            try:
                ray.init(address=address, **kwargs)
            except (ConnectionError, ValueError, RuntimeError) as e:
                raise EnvironmentSetupError(
                    f"cannot connect to the Ray cluster at {address!r}: {e}. Start it with "
                    "`ray start --head` (or pass --ray-address local for a one-machine instance)"
                ) from e
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(fn)
        pending = [task.remote(job) for job in work]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield ray.get(done[0])
            except ray.exceptions.RayTaskError as e:
                cause = getattr(e, "cause", None)
                if isinstance(cause, MpahrlError):
                    raise cause from None
                raise
    finally:
        if started:
            ray.shutdown()

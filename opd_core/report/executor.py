"""Run independent sweep tasks in parallel: local worker processes, or a Dask cluster.

Each task is a plain function call on picklable arguments (pickle is used here only as the
transport between processes, never for a file). Results come back in task order, whatever
order they finish in, so a report is the same however it was scheduled.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Sequence

from ..errors import InputError


def run_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    on_done: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """Call ``fn(*task)`` for every task and return the results in task order.

    Parameters
    ----------
    workers : int or None
        Local worker processes; None = one per core, 1 = run in this process (no pool).
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://host:port``); overrides ``workers``.
    on_done : callable(index, result), optional
        Called in this process as each task finishes (for progress).
    """
    if scheduler:
        return _run_dask(fn, tasks, scheduler, on_done)
    n = (os.cpu_count() or 1) if workers is None else workers
    if n < 1:
        raise InputError(f"workers = {workers!r} must be >= 1; give a positive number of processes")
    results: list[Any] = [None] * len(tasks)
    if n == 1 or len(tasks) <= 1:
        for k, task in enumerate(tasks):
            results[k] = fn(*task)
            if on_done:
                on_done(k, results[k])
        return results
    # spawn, not fork: numba's threading layer and a forked parent do not mix. Workers load the
    # compiled kernels from numba's on-disk cache.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(n, len(tasks)), mp_context=ctx) as pool:
        futures = {pool.submit(fn, *task): k for k, task in enumerate(tasks)}
        for fut in as_completed(futures):
            k = futures[fut]
            results[k] = fut.result()
            if on_done:
                on_done(k, results[k])
    return results


def _run_dask(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[Any, ...]],
    address: str,
    on_done: Callable[[int, Any], None] | None,
) -> list[Any]:
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise InputError(
            f"--scheduler {address!r} needs dask.distributed; install it with "
            f"`pip install 'dask[distributed]'` or run without --scheduler"
        ) from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"cannot reach the Dask scheduler at {address!r} ({exc}); check the address or run "
            f"without --scheduler to use local worker processes"
        ) from None
    try:
        # pure=False: identical arguments must still run (timings are repeated on purpose).
        futures = [client.submit(fn, *task, pure=False) for task in tasks]
        index = {fut.key: k for k, fut in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        for fut in dask_completed(futures):
            k = index[fut.key]
            results[k] = fut.result()
            if on_done:
                on_done(k, results[k])
        return results
    finally:
        client.close()

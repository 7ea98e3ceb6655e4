"""Independent tasks of the offset search on several threads, results in the order given.

The search's work is NumPy on arrays of thousands of elements (ufunc loops, ``matmul``, the
``linalg`` gufuncs), which releases the GIL, so Python threads share it out over the cores
(:mod:`wandcal.sync.offsets`: the camera pairs of a round; :mod:`wandcal.sync.epipolar`: the
chunks of candidate sets, fitted or relabelled). Each task computes what it would alone and the results are collected
in the order of the tasks: no number depends on the thread count.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

__all__ = ["available_cores", "thread_map"]


def available_cores() -> int:
    """The cores this process may run on: ``os.sched_getaffinity(0)`` where the platform has it
    (a container's or ``taskset``'s limit), else ``os.cpu_count()``; at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_map(fn, items, threads: int) -> list:
    """``[fn(x) for x in items]``, on ``min(threads, len(items))`` threads.

    One thread (or one item) runs in the caller's thread with no pool. Otherwise a pool is made
    for the call and shut down before it returns (no thread outlives it); an exception of a task
    is raised unchanged, the first in the order of ``items`` that raised, as the loop would, and
    the tasks not started yet are cancelled.
    """
    items = list(items)
    n = min(int(threads), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(n, thread_name_prefix="wandcal-sync") as pool:
        futures = [pool.submit(fn, x) for x in items]
        try:
            return [f.result() for f in futures]
        except BaseException:
            for f in futures:
                f.cancel()
            raise

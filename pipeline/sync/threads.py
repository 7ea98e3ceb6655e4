"""Independent tasks of the offset search on several threads, results in the order given.

The search's work is NumPy on arrays of thousands of elements (ufunc loops, ``matmul``, the
``linalg`` gufuncs), which releases the GIL, so Python threads share it out over the cores
(:mod:`wandcal.sync.offsets`: the camera pairs of a round; :mod:`wandcal.sync.epipolar`: the
chunks of candidate sets, fitted or relabelled). Each task computes what it would alone and the results are collected
in the order of the tasks: no number depends on the thread count.
"""

from __future__ import annotations

import os
import threading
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
    """``[fn(x) for x in items]``, on ``min(threads, len(items))`` threads: the caller's and
    helpers from a pool made for the call, each taking the next item not yet taken.

    One thread (or one item) runs in the caller's thread with no pool. The caller works too, so
    it holds on to its core rather than sleeping while the helpers work. No helper outlives the
    call. An exception of a task is raised unchanged: once a task raises no further item is
    taken, so every item before the first that raised (in the order of ``items``) was run to
    its end and that first one's exception is raised, as the loop would raise it.
    """
    items = list(items)
    n = min(int(threads), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    results, errors = [None] * len(items), {}
    lock, order = threading.Lock(), iter(range(len(items)))

    def work():
        while True:
            with lock:
                k = None if errors else next(order, None)
            if k is None:
                return
            try:
                results[k] = fn(items[k])
            except BaseException as e:
                with lock:
                    errors[k] = e
                return

    with ThreadPoolExecutor(n - 1, thread_name_prefix="wandcal-sync") as pool:
        helpers = [pool.submit(work) for _ in range(n - 1)]
        work()
    for h in helpers:
        h.result()
    if errors:
        raise errors[min(errors)]
    return results

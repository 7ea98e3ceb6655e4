"""Where detection tasks run: worker processes here, or a Dask distributed cluster.

One ``concurrent.futures.Executor`` interface for both, so the detect stage has one code path:
``--jobs N`` gives ``N`` local worker processes (:func:`wandcal.stages.detect.process_pool`);
``--scheduler ADDRESS`` sends the same tasks to a Dask cluster through
``distributed.Client.get_executor()`` (the optional ``dask`` extra: ``pip install 'wandcal[dask]'``).
On a cluster every worker needs wandcal installed and must see the frames at the same path (a
shared file system); tasks carry file names, never decoded frames, and return blobs only.

``ADDRESS`` is a scheduler address (``tcp://host:8786``), or ``local`` / ``local:N`` for a
``LocalCluster`` of ``N`` single-threaded worker processes on this machine (default ``--jobs``):
the same code path without a cluster, e.g. to try it.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import sys
import threading

__all__ = ["detection_executor", "exit_with_parent", "import_in_background", "parse_scheduler"]

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 20


def import_in_background(module: str) -> threading.Thread | None:
    """Start importing ``module`` in a background thread while the caller goes on, e.g. waiting
    for its worker processes to start (rerun and scipy.spatial take a noticeable part of a
    second: ``python -X importtime -c "import rerun"``); the first use afterwards waits for it
    through Python's import lock. None when it is imported already."""
    if module in sys.modules:
        return None
    thread = threading.Thread(target=importlib.import_module, args=(module,), name=f"import-{module}", daemon=True)
    thread.start()
    return thread


def exit_with_parent() -> threading.Thread | None:
    """In a worker process: end it as soon as the process that started it is gone (None in a
    process that was not started by :mod:`multiprocessing`).

    A ``ProcessPoolExecutor``'s workers outlive a parent killed with SIGKILL (or crashed): each
    holds both ends of its task queue, so it never sees the queue close, and waits on it for
    ever. The parent's sentinel (:func:`multiprocessing.parent_process`), which becomes ready
    when the parent dies, is watched by a daemon thread instead."""
    import multiprocessing as mp
    import os

    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return None

    def watch():
        from multiprocessing.connection import wait

        wait([parent.sentinel])
        os._exit(1)  # no clean-up to do: the task's result has no one to go to

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


def parse_scheduler(address: str, jobs: int) -> tuple[str, int | None]:
    """``("local", n_workers)`` or ``(address, None)``; a bad ``local:N`` raises ValueError."""
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"--scheduler needs an address such as tcp://host:8786 or local, got {address!r}")
    address = address.strip()
    if address == "local":
        return "local", max(1, int(jobs))
    if address.startswith("local:"):
        n = address.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--scheduler local:N needs a positive number of workers, got {address!r}")
        return "local", int(n)
    return address, None


@contextlib.contextmanager
def detection_executor(jobs: int, scheduler: str | None = None):
    """A ``concurrent.futures.Executor`` for the detect stage's tasks.

    Parameters
    ----------
    jobs : int
        Local worker processes when ``scheduler`` is None (and the default size of ``local``).
    scheduler : str, optional
        A Dask scheduler address, ``local`` or ``local:N`` (module docstring).

    Yields
    ------
    concurrent.futures.Executor
        Shut down (and the Dask client closed) when the block ends.

    Raises
    ------
    ValueError
        ``scheduler`` given but the ``distributed`` package is missing, the address is malformed,
        or the scheduler cannot be reached (the message names the address).
    """
    if scheduler is None:
        from wandcal.stages.detect import process_pool

        with process_pool(jobs) as pool:
            yield pool
        return
    address, n_local = parse_scheduler(scheduler, jobs)
    try:
        import distributed
    except ImportError:
        raise ValueError("--scheduler needs Dask distributed: pip install 'wandcal[dask]'") from None
    cluster = None
    try:
        if n_local is not None:
            cluster = distributed.LocalCluster(n_workers=n_local, threads_per_worker=1, processes=True,
                                               dashboard_address=None)
            client = distributed.Client(cluster)
        else:
            client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as e:
        if cluster is not None:
            cluster.close()
        raise ValueError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({type(e).__name__}: {e})") from None
    log.info("detection on Dask scheduler %s (%d workers)", client.scheduler.address,
             len(client.scheduler_info().get("workers", {})))
    try:
        executor = client.get_executor(pure=False)
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()

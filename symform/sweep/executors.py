"""Where the runs of a sweep go: local processes, threads, or a Dask cluster; and how they are cut into tasks.

A run is plain data (:class:`~symform.sweep.spec.SweepRun`), so it goes to any
:class:`concurrent.futures.Executor`. :func:`make_executor` builds one:

* ``"processes"`` (default, every core): a :class:`~concurrent.futures.ProcessPoolExecutor`,
  one run per task (its per-task cost is a pipe write, ~0.1 ms);
* ``"threads"``: the compiled path releases the GIL while it integrates;
* Dask (``dask=ADDRESS`` for a running scheduler, ``dask_local=N`` for a
  ``dask.distributed.LocalCluster`` of N worker processes, one thread each, no dashboard, the
  workers' statistical profiler off): a :class:`DaskExecutor`. A Dask ``Client`` itself is not
  an Executor (``concurrent.futures.as_completed`` rejects its futures) and with ``pure=True``
  Dask hands back results it already holds instead of running again (a repeated sweep "took"
  0.02 s), so tasks are submitted with ``pure=False``. A Dask task costs milliseconds of
  scheduler and client time (256 empty tasks took 1.4-2.4 s on the loaded 2-core machine,
  32 took 0.3 s), so runs go to Dask in batches (:func:`batches`: guided sizes, large first,
  single runs at the end so no worker waits long for the last one); each run is still saved
  the moment it finishes, by the worker (:func:`symform.sweep.task.run_sweep_batch`).

A ``LocalCluster``'s worker processes are forked from this process where local process pools
fork too (Linux before Python 3.14): they start with NumPy, CasADi and symform already
imported (the cluster started in 0.5 s instead of 4.5 s on the loaded machine, and the
first task of each worker no longer imports symform, ~1 s there), as the process pool's
workers do. ``start_method="spawn"`` restores Dask's default.

Forking from a process with threads has one hazard: a lock that another thread holds at the
fork stays held in the child. A Nanny forks its worker from a helper thread while the event
loop thread logs its ``INFO`` lines ("Start Nanny at ..."); a worker forked in that instant got
its logging handler's stream held, and its own first ``INFO`` line ("Start worker at ...")
waited on it forever (seen once in a test run: the cluster never finished starting). So a
forked cluster is started with the ``distributed`` loggers at ``WARNING``: neither the parent
nor the children take a handler's lock for those lines. The level is restored when the
executor shuts down (the workers keep it).
"""
from __future__ import annotations

import logging
import math
import multiprocessing
import os
from concurrent.futures import Executor

from ..errors import ParameterError

__all__ = ["make_executor", "DaskExecutor", "batches", "MAX_BATCH"]

#: The largest number of runs in one Dask task (a batch is the unit a worker cannot share).
MAX_BATCH = 16


class DaskExecutor(Executor):
    """An Executor over a ``dask.distributed.Client``: ``pure=False`` submissions, and its worker count.

    ``client``: the Dask client; ``cluster``: the ``LocalCluster`` it owns (closed with it), or
    ``None``; ``workers``: how many worker threads to cut the batches for (default: those
    connected when a sweep starts; give it for a cluster that is still scaling up).
    """

    batched = True

    def __init__(self, client, cluster=None, *, workers: int | None = None, restore=None):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ParameterError(f"workers: expected a positive integer, received {workers!r}")
        self.client, self.cluster, self._workers = client, cluster, workers
        self._restore = restore                         # called once the cluster is closed
        self._ex = client.get_executor(pure=False)     # pure=True would hand back cached results, not rerun

    @property
    def workers(self) -> int:
        """``workers`` if given, else the worker threads the scheduler knows now (at least 1)."""
        return self._workers or max(1, sum(self.client.nthreads().values()))

    def submit(self, fn, /, *args, **kwargs):
        return self._ex.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._ex.shutdown(wait=wait)
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        if self._restore is not None:
            self._restore()
            self._restore = None


def batches(items: list, workers: int, *, per_worker: int = 4, largest: int = MAX_BATCH) -> list[list]:
    """``items`` cut in order into guided batches: each ``ceil(remaining / (per_worker * workers))``, at most
    ``largest``, at least 1 (large batches first, single items at the end)."""
    if workers < 1 or per_worker < 1 or largest < 1:
        raise ParameterError(f"batches: expected positive workers, per_worker and largest, received "
                             f"{workers}, {per_worker}, {largest}")
    out, i = [], 0
    while i < len(items):
        size = min(largest, max(1, math.ceil((len(items) - i) / (per_worker * workers))))
        out.append(items[i:i + size])
        i += size
    return out


def _forks() -> bool:
    """Whether local process pools fork on this platform (then a LocalCluster's workers may too)."""
    return multiprocessing.get_start_method(allow_none=False) == "fork"


def _dask(dask: str | None, dask_local: int | None, start_method: str | None) -> DaskExecutor:
    try:
        import dask as dask_mod
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ParameterError("executor: expected dask.distributed installed for --dask / --dask-local, "
                             "received ImportError (pip install 'symform[dask]')") from None
    if dask_local is None:
        return DaskExecutor(Client(dask))
    if isinstance(dask_local, bool) or not isinstance(dask_local, int) or dask_local < 1:
        raise ParameterError(f"dask_local: expected a positive number of workers, received {dask_local!r}")
    method = start_method or ("fork" if _forks() else "spawn")
    if method not in ("fork", "spawn", "forkserver"):
        raise ParameterError(f"start_method: expected 'fork', 'spawn' or 'forkserver', received {method!r}")
    restore = _quiet_distributed() if method == "fork" else None      # the fork hazard: module docstring
    try:
        # read when the nannies start their workers (fork) and passed to the workers' config
        with dask_mod.config.set({"distributed.worker.multiprocessing-method": method,
                                  "distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=dask_local, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            try:
                client = Client(cluster)
            except BaseException:
                cluster.close()
                raise
    except BaseException:
        if restore is not None:
            restore()
        raise
    return DaskExecutor(client, cluster, restore=restore)


def _quiet_distributed():
    """Raise the ``distributed`` logger to ``WARNING`` (if it is more verbose); returns what restores it."""
    log = logging.getLogger("distributed")
    before = log.level
    if log.getEffectiveLevel() < logging.WARNING:
        log.setLevel(logging.WARNING)
    return lambda: log.setLevel(before)


def make_executor(kind: str = "processes", workers: int | None = None, *, dask: str | None = None,
                  dask_local: int | None = None, start_method: str | None = None):
    """An Executor and a closer: ``(executor or None, close())``.

    ``kind``: ``"processes"`` (default; ``workers`` defaults to every core), ``"threads"``,
    ``"serial"`` (``None``: runs in this thread). ``dask``: the address of a running Dask
    scheduler; ``dask_local``: start a ``dask.distributed.LocalCluster`` with that many worker
    processes (one thread each; ``start_method``: how its workers start, default ``"fork"``
    where local process pools fork, else ``"spawn"``). Dask executors (:class:`DaskExecutor`)
    submit with ``pure=False``.
    """
    if dask is not None or dask_local is not None:
        ex = _dask(dask, dask_local, start_method)
        return ex, ex.shutdown
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ParameterError(f"workers: expected a positive integer, received {workers!r}")
    workers = workers or os.cpu_count() or 1
    if kind == "serial":
        return None, lambda: None
    if kind == "threads":
        from concurrent.futures import ThreadPoolExecutor

        ex = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="symform-sweep")
    elif kind == "processes":
        from concurrent.futures import ProcessPoolExecutor

        ex = ProcessPoolExecutor(max_workers=workers)
    else:
        raise ParameterError(f"executor: expected 'processes', 'threads' or 'serial', received {kind!r}")
    return ex, lambda: ex.shutdown(wait=True, cancel_futures=True)

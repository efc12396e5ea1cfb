"""One interface to run independent jobs: in this process, on a local process pool, or on Dask.

Monte Carlo trials and the chunks of frames of a sequence evaluation are independent jobs
(each takes all its randomness from its own seed), so they can run anywhere and in any order.
An :class:`Executor` maps a module-level function over a list of picklable items and returns
the results in the items' order:

* :class:`LocalExecutor` (the default): a :class:`concurrent.futures.ProcessPoolExecutor`
  with one BLAS thread per worker; one worker runs in this process, without a pool.
* :class:`DaskExecutor`: Dask distributed, on a :class:`distributed.LocalCluster` that it
  starts (``n_workers`` processes, one thread each) or on an existing cluster whose scheduler
  address is given. Install it with ``pip install "radar-odom[dask]"``.

:func:`make_executor` picks one from the command-line style options
``workers`` / ``dask_workers`` / ``scheduler``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, Protocol, TypeVar, runtime_checkable

from radar_odom.errors import ConfigError

__all__ = ["Executor", "LocalExecutor", "DaskExecutor", "make_executor", "worker_count"]

S = TypeVar("S")
R = TypeVar("R")


def worker_count(workers: int | None) -> int:
    """Validated number of local workers: ``workers``, or every core when None."""
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers must be a positive integer or None, got {workers!r}")
    return workers


@runtime_checkable
class Executor(Protocol):
    """Runs ``fn`` over ``items`` and returns ``[fn(x) for x in items]`` in order."""

    def map(
        self, fn: Callable[[S], R], items: Iterable[S], progress: bool = False, desc: str = "jobs"
    ) -> list[R]:
        """Apply a module-level (picklable) function to every item.

        Parameters
        ----------
        fn : callable
            Function of one item; must be importable by the workers (module level).
        items : iterable
            Picklable job descriptions.
        progress : bool
            Show a tqdm progress bar.
        desc : str
            Label of the progress bar.

        Returns
        -------
        list
            The results in the order of ``items``. The first exception of a job is re-raised.
        """
        ...

    def close(self) -> None:
        """Release the workers (a no-op for executors that own none)."""
        ...


def _progress_bar(progress: bool, total: int, desc: str) -> Any:
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="job")


def _one_thread(fn: Callable[[S], R], item: S) -> R:
    """``fn(item)`` with one BLAS / OpenMP thread.

    Every executor runs its jobs this way, so a job's floating-point result does not depend
    on where it ran (multi-threaded BLAS sums in another order) and workers as many as the
    cores do not oversubscribe them.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return fn(item)


class LocalExecutor:
    """Jobs on local processes (:class:`concurrent.futures.ProcessPoolExecutor`).

    Parameters
    ----------
    workers : int, optional
        Worker processes; every core when None. ``1`` runs the jobs one after the other in
        this process (no pickling, easiest to debug).

    Notes
    -----
    A pool is made for each :meth:`map` call and shut down after it. Every job runs with one
    BLAS / OpenMP thread, in the pool and in this process alike, so that results do not
    depend on the number of workers. On Linux the pool forks, so the workers run the code
    the parent had imported.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = worker_count(workers)

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def map(
        self, fn: Callable[[S], R], items: Iterable[S], progress: bool = False, desc: str = "jobs"
    ) -> list[R]:
        """See :meth:`Executor.map`."""
        jobs = list(items)
        bar = _progress_bar(progress, len(jobs), desc)
        n_workers = min(self.workers, max(len(jobs), 1))
        try:
            if n_workers == 1:
                results = []
                for job in jobs:
                    results.append(_one_thread(fn, job))
                    if bar is not None:
                        bar.update()
                return results
            from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

            pool = ProcessPoolExecutor(max_workers=n_workers)
            try:
                futures = [pool.submit(_one_thread, fn, job) for job in jobs]
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        if future.exception() is not None:
                            raise future.exception()  # type: ignore[misc]
                    if bar is not None:
                        bar.update(len(done))
                return [f.result() for f in futures]
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            finally:
                pool.shutdown(wait=True)
        finally:
            if bar is not None:
                bar.close()

    def close(self) -> None:
        """Nothing to release (pools live only within :meth:`map`)."""

    def __enter__(self) -> "LocalExecutor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DaskExecutor:
    """Jobs on Dask distributed: a LocalCluster it starts, or an existing scheduler.

    Parameters
    ----------
    n_workers : int, optional
        Start a :class:`distributed.LocalCluster` with this many worker processes, one thread
        each (Dask's nanny sets one BLAS thread per worker). Default: every core.
    address : str, optional
        Scheduler address of an existing cluster (``tcp://host:8786``); excludes ``n_workers``.
        The workers need ``radar_odom`` installed, at the same version.

    Raises
    ------
    ConfigError
        When both are given, or when ``distributed`` is not installed.

    Notes
    -----
    The cluster (if started here) and the client live until :meth:`close` (or the end of a
    ``with`` block). Results come back in the items' order; they do not depend on which
    worker ran which job.
    """

    def __init__(self, n_workers: int | None = None, address: str | None = None) -> None:
        if n_workers is not None and address is not None:
            raise ConfigError(
                "DaskExecutor: give n_workers (a LocalCluster) or address (a cluster), not both"
            )
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - depends on the installation
            raise ConfigError(
                'Dask execution needs the distributed package: pip install "radar-odom[dask]"'
            ) from exc
        self._cluster = None
        if address is None:
            self._cluster = LocalCluster(
                n_workers=worker_count(n_workers),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            self.client = Client(self._cluster)
        else:
            if not isinstance(address, str) or not address:
                raise ConfigError(
                    f"DaskExecutor: address must be a scheduler address string, got {address!r}"
                )
            try:
                self.client = Client(address, timeout="20s")
            except OSError as exc:
                raise ConfigError(
                    f"DaskExecutor: no Dask scheduler reachable at {address!r} ({exc})"
                ) from exc
        self.address = self.client.scheduler.address

    def __repr__(self) -> str:
        return f"DaskExecutor(address={self.address!r})"

    def map(
        self, fn: Callable[[S], R], items: Iterable[S], progress: bool = False, desc: str = "jobs"
    ) -> list[R]:
        """See :meth:`Executor.map`. Jobs are submitted with ``pure=False`` (no result reuse)."""
        from distributed import as_completed

        jobs = list(items)
        futures = self.client.map(partial(_one_thread, fn), jobs, pure=False)
        bar = _progress_bar(progress, len(jobs), desc)
        try:
            for future in as_completed(futures):
                if future.status == "error":
                    try:
                        future.result()  # raises the job's exception, with its traceback
                    finally:
                        self.client.cancel(futures)
                if bar is not None:
                    bar.update()
            return self.client.gather(futures)
        finally:
            if bar is not None:
                bar.close()

    def close(self) -> None:
        """Close the client and the cluster started here (an external cluster keeps running)."""
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def __enter__(self) -> "DaskExecutor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_executor(
    workers: int | None = None, dask_workers: int | None = None, scheduler: str | None = None
) -> Executor:
    """The executor the command-line options ask for.

    Parameters
    ----------
    workers : int, optional
        Local processes (default: every core); used when neither Dask option is given.
    dask_workers : int, optional
        Start a Dask LocalCluster with this many workers.
    scheduler : str, optional
        Connect to the Dask scheduler at this address.

    Returns
    -------
    Executor
        :class:`LocalExecutor` by default, :class:`DaskExecutor` with either Dask option.
    """
    if dask_workers is not None and scheduler is not None:
        raise ConfigError(
            "give --dask-workers (a local Dask cluster) or --scheduler (an existing one), not both"
        )
    if dask_workers is not None or scheduler is not None:
        if workers is not None:
            raise ConfigError("--workers is for the local process pool; with Dask use --dask-workers")
        return DaskExecutor(n_workers=dask_workers, address=scheduler)
    return LocalExecutor(workers)

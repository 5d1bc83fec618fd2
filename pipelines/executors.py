"""Where tasks run: a local process pool (the default) or a dask.distributed cluster.

An executor only maps :func:`pipelines.tasks.run_task` over task specs and yields the results as they
complete; stages never see it. Both executors run the same function on the same specs, and every task
writes its own files, so the output does not depend on the executor or on completion order.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

log = logging.getLogger(__name__)


class Executor:
    """Context manager with ``map_unordered(fn, items)``."""

    name = "executor"

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        raise NotImplementedError


class LocalExecutor(Executor):
    """A pool of ``workers`` processes (``spawn``: no state inherited from the driver); 1 runs inline.

    A task that raises stops the run with that error; tasks already finished keep their markers.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self._pool: ProcessPoolExecutor | None = None

    def map_unordered(self, fn, items):
        items = list(items)
        if self.workers == 1 or len(items) <= 1:
            for it in items:
                yield fn(it)
            return
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))
        futures = [self._pool.submit(fn, it) for it in items]
        try:
            for f in as_completed(futures):
                yield f.result()
        finally:
            for f in futures:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor(Executor):
    """dask.distributed: ``address`` of a running scheduler, or ``local`` for a LocalCluster.

    The local cluster has ``workers`` worker processes with one thread each (our stages are numpy code
    holding the GIL; processes scale, threads do not). Workers of a remote cluster need this package
    installed and the input and output folders on a filesystem they share with the driver.
    """

    name = "dask"

    def __init__(self, address: str = "local", workers: int = 2):
        try:
            from distributed import Client, LocalCluster
        except ImportError as e:  # the optional extra
            raise ImportError("the dask executor needs dask.distributed: pip install 'mobjaverse[pipeline]'") from e
        self.cluster = None
        if address == "local":
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                        dashboard_address=None, silence_logs=logging.ERROR)  # fmt: skip
            self.client = Client(self.cluster)
        else:
            self.client = Client(address)
        log.info("dask executor: %s", self.client)

    def map_unordered(self, fn, items):
        from distributed import as_completed as dask_completed

        items = list(items)
        if not items:
            return
        futures = self.client.map(fn, items, pure=False)
        try:
            for f in dask_completed(futures):
                yield f.result()
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                self.client.cancel(pending)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(scheduler: str | None = None, workers: int | None = None) -> Executor:
    """``scheduler=None`` gives the local pool; ``local`` or an address gives dask."""
    if scheduler:
        return DaskExecutor(scheduler, workers or 2)
    return LocalExecutor(workers)

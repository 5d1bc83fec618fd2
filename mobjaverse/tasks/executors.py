"""Where tasks run: inline, a local process pool, or a dask.distributed cluster, with crash recovery.

An executor maps one top-level function over picklable task specs and yields ``(spec, outcome)`` as
tasks complete; the outcome is the function's result, or a :class:`WorkerLost` when the process running
the task died. Every task writes its own files and marker, so the output does not depend on the executor,
on the order of completion, or on how often a task was retried. :func:`run_tasks` adds the recovery every
stage gets: a task whose worker died is retried on a fresh worker, and one that dies twice is rerun in
isolated mode (one process per item, :mod:`mobjaverse.tasks.isolate`), where only the offending item is
lost. Workers die with the driver (:func:`mobjaverse.tasks.worker.die_with_parent`).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .worker import TaskWorkerPlugin, init_worker

log = logging.getLogger(__name__)


class WorkerLost:
    """Outcome of a task whose worker process died; ``final`` when the engine already retried it."""

    def __init__(self, message: str, final: bool = False):
        self.message, self.final = message, final

    def __repr__(self) -> str:
        return f"WorkerLost({self.message!r}, final={self.final})"


class Executor:
    """Context manager with ``map_unordered(fn, items) -> iterator of (item, result | WorkerLost)``."""

    name = "executor"
    #: whether tasks run in processes of their own (False: a crash would take the driver down)
    isolates = True

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def map_unordered(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        raise NotImplementedError


class InlineExecutor(Executor):
    """Runs tasks one after another in the driver (debugging, tiny inputs)."""

    name = "inline"
    isolates = False

    def map_unordered(self, fn, items):
        for it in items:
            yield it, fn(it)


class LocalExecutor(Executor):
    """A pool of ``workers`` processes; 1 or fewer runs inline.

    ``start_method`` ``spawn`` (the default) inherits nothing from the driver; ``fork`` starts faster and
    inherits the driver's state (ingest uses it where available, as its readers registry may be extended).

    ``inline=False`` forces a pool even for one worker (ingest does, so a crashing reader never takes the
    driver down). Each worker dies with the driver and owns its resources (:func:`~.worker.resource`).
    A task that raises stops the run with that error; tasks already finished keep their markers.
    """

    name = "local"

    def __init__(self, workers: int | None = None, inline: bool | None = None, start_method: str = "spawn"):
        self.workers = max(1, workers or os.cpu_count() or 1)
        if start_method not in multiprocessing.get_all_start_methods():
            start_method = "spawn"
        self.start_method = start_method
        self.inline = self.workers == 1 if inline is None else inline
        self.isolates = not self.inline
        self._pool: ProcessPoolExecutor | None = None

    def _make_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context(self.start_method)
        level = logging.getLogger().level
        return ProcessPoolExecutor(
            self.workers, mp_context=ctx, initializer=init_worker, initargs=(os.getpid(), level)
        )

    def map_unordered(self, fn, items):
        items = list(items)
        if self.inline:
            for it in items:
                yield it, fn(it)
            return
        if self._pool is None:
            self._pool = self._make_pool()
        futures = {self._pool.submit(fn, it): it for it in items}
        broken = False
        try:
            for f in as_completed(futures):
                try:
                    yield futures[f], f.result()
                except BrokenProcessPool as e:
                    broken = True
                    yield futures[f], WorkerLost(str(e) or "a worker process died")
        finally:
            for f in futures:
                f.cancel()
            if broken:  # a broken pool takes no more work: the next map starts a fresh one
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor(Executor):
    """dask.distributed: ``address`` of a running scheduler, or ``local`` for a LocalCluster.

    The local cluster has ``workers`` worker processes with one thread each (our stages are numpy code
    holding the GIL; processes scale, threads do not). Workers of a remote cluster need this package
    installed and the input and output folders on storage they share with the driver. Every worker gets
    :class:`~.worker.TaskWorkerPlugin` (dies with its parent, closes its resources on teardown). A task
    whose worker dies is retried by the scheduler; after its ``allowed-failures`` it comes back as a
    final :class:`WorkerLost` and :func:`run_tasks` reruns it isolated. ``processes=False`` runs the local
    cluster's workers as threads of the driver (tests, debugging: no crash isolation).
    """

    name = "dask"

    def __init__(self, address: str = "local", workers: int = 2, processes: bool = True):
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError as e:  # the optional extra
            raise ImportError("the dask executor needs dask.distributed: pip install 'mobjaverse[pipeline]'") from e
        dask.config.set({"distributed.scheduler.allowed-failures": 1})
        self.cluster = None
        if address == "local":
            # worker processes talk over 127.0.0.1; worker threads in-process (inproc://, no socket at all)
            where = {"host": "127.0.0.1"} if processes else {}
            self.cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=processes,
                **where,
                dashboard_address="127.0.0.1:0",
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
        else:
            self.client = Client(address)
        self.client.register_plugin(_dask_plugin())
        log.info("dask executor: %s", self.client)

    def map_unordered(self, fn, items):
        from distributed import KilledWorker
        from distributed import as_completed as dask_completed

        items = list(items)
        if not items:
            return
        futures = self.client.map(fn, items, pure=False)
        index = {f.key: it for f, it in zip(futures, items, strict=True)}
        try:
            for f in dask_completed(futures):
                try:
                    yield index[f.key], f.result()
                except KilledWorker as e:
                    yield index[f.key], WorkerLost(str(e), final=True)
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                self.client.cancel(pending)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _dask_plugin():
    from distributed.diagnostics.plugin import WorkerPlugin

    class _Plugin(TaskWorkerPlugin, WorkerPlugin):
        pass

    return _Plugin()


def make_executor(
    scheduler: str | None = None, workers: int | None = None, inline: bool | None = None, start_method: str = "spawn"
) -> Executor:
    """``scheduler=None`` gives the local pool (``workers`` processes); ``local`` or an address gives dask."""
    if scheduler:
        return DaskExecutor(scheduler, workers or 2)
    return LocalExecutor(workers, inline=inline, start_method=start_method)


def run_tasks(
    executor: Executor,
    fn: Callable[[Any], Any],
    specs: list[Any],
    isolated: Callable[[Any], Any],
    key: Callable[[Any], Any] = id,
    on_result: Callable[[Any, Any], None] | None = None,
) -> None:
    """Run ``fn`` over ``specs`` on ``executor``; a task whose worker dies twice runs as ``isolated(spec)``.

    ``isolated`` runs in the driver and must itself keep each item in a process of its own.
    """
    deaths: Counter = Counter()
    pending = list(specs)
    while pending:
        lost = []
        for spec, out in executor.map_unordered(fn, pending):
            if isinstance(out, WorkerLost):
                deaths[key(spec)] += 2 if out.final else 1
                lost.append(spec)
            elif on_result is not None:
                on_result(spec, out)
        if lost:
            log.warning("a worker process died; retrying %d task(s)", len(lost))
        pending = []
        for spec in lost:
            if deaths[key(spec)] >= 2:
                log.warning("task %s lost its worker twice: running it one item per process", key(spec))
                out = isolated(spec)
                if on_result is not None:
                    on_result(spec, out)
            else:
                pending.append(spec)

"""Where curation tasks run: the library's executors (:mod:`mobjaverse.tasks.executors`), re-exported.

Ingest and curation share one implementation: a local process pool (the default), inline, or a
dask.distributed cluster (``--scheduler ADDRESS|local``), each with the same crash recovery and with
workers that die with the driver. Stages never see the executor.
"""

from mobjaverse.tasks.executors import DaskExecutor, Executor, InlineExecutor, LocalExecutor, WorkerLost, make_executor

__all__ = ["DaskExecutor", "Executor", "InlineExecutor", "LocalExecutor", "WorkerLost", "make_executor"]

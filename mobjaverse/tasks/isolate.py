"""Crash isolation: run one item in a process of its own, so an item that kills its process costs only itself.

The executors retry a task whose worker died; a task caught in a second death is rerun in *isolated*
mode, where the stage runs each item through :func:`call_isolated`. A segfault, ``os._exit`` or the OOM
killer then surfaces as :class:`WorkerCrashed` for that one item, which the stage records (a failure row,
a decision row) before going on with the next.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .worker import init_worker


class WorkerCrashed(RuntimeError):
    """The process running an item died (signal, ``os._exit``, out of memory)."""

    reason = "worker_crashed"


def _context():
    # fork is fast (no re-import); fall back to spawn where it does not exist
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def call_isolated(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a fresh child process; raises :class:`WorkerCrashed` when that process dies."""
    import os

    with ProcessPoolExecutor(max_workers=1, mp_context=_context(), initializer=init_worker,
                             initargs=(os.getpid(),)) as one:  # fmt: skip
        try:
            return one.submit(fn, *args).result()
        except BrokenProcessPool:
            raise WorkerCrashed("the process running this item died") from None

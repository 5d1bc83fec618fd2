"""What every executor worker process does at start: die with its parent, and own long-lived resources.

* :func:`die_with_parent`: a worker must not outlive the process that started it (a killed driver would
  otherwise leave workers writing into the folder a restarted run is using). On Linux the kernel delivers
  SIGKILL when the parent dies (``prctl(PR_SET_PDEATHSIG)``); elsewhere a daemon thread polls the parent.
* :func:`resource`: a per-process registry of expensive helpers (a pool of Blender workers), created on
  first use in a worker and closed when the worker exits, so they are started once per executor worker,
  never per task or file. The local pool closes them from a multiprocessing finaliser, dask through
  :class:`TaskWorkerPlugin`'s ``teardown``.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from . import watchdog

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
_resources: dict[Any, Any] = {}
_lock = threading.Lock()
_finaliser_registered = False


def die_with_parent(parent_pid: int | None = None) -> None:
    """Make this process end when its parent does (SIGKILL on Linux, a watch thread elsewhere)."""
    parent = os.getppid() if parent_pid is None else parent_pid
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0:
                if os.getppid() != parent:  # the parent died before the call
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def init_worker(parent_pid: int | None = None, log_level: int = logging.WARNING) -> None:
    """The initialiser of a local pool worker (and the set-up of a dask worker)."""
    die_with_parent(parent_pid)
    watchdog.allow_exit()  # an item stuck past its limits may end this process (the driver maps the exit code)
    logging.getLogger().setLevel(log_level)
    logging.getLogger("pygltflib").setLevel(logging.ERROR)
    global _finaliser_registered
    if not _finaliser_registered:
        from multiprocessing import util

        util.Finalize(None, close_resources, exitpriority=10)
        _finaliser_registered = True


def resource(key: Any, factory: Callable[[], Any]) -> Any:
    """The process's resource under ``key``, made by ``factory()`` on first use (it must have ``close()``)."""
    with _lock:
        r = _resources.get(key)
        if r is None:
            r = _resources[key] = factory()
            log.info("worker %d: started %s", os.getpid(), key if isinstance(key, str) else key[0])
        return r


def drop_resource(key: Any) -> None:
    """Close and forget one resource (after it broke)."""
    with _lock:
        r = _resources.pop(key, None)
    if r is not None:
        _close(r)


def close_resources() -> None:
    """Close every resource of this process (worker shutdown)."""
    with _lock:
        items = list(_resources.values())
        _resources.clear()
    for r in items:
        _close(r)


def _close(r: Any) -> None:
    try:
        r.close()
    except Exception:  # closing on the way out must not mask the real error
        log.warning("closing %r failed", r, exc_info=True)


def resource_count() -> int:
    return len(_resources)


class TaskWorkerPlugin:
    """A dask ``WorkerPlugin``: worker processes die with their parent and close their resources on teardown."""

    name = "mobjaverse-tasks"

    def __init__(self):
        self.driver_pid = os.getpid()  # made in the driver, unpickled in each worker

    def setup(self, worker=None) -> None:
        if os.getpid() != self.driver_pid:  # a worker process (not a worker thread of the driver's own cluster)
            die_with_parent()
            watchdog.allow_exit()
        logging.getLogger("pygltflib").setLevel(logging.ERROR)

    def teardown(self, worker=None) -> None:
        close_resources()

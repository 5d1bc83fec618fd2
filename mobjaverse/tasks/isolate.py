"""Crash isolation: run one item in a process of its own, so an item that kills its process costs only itself.

The executors retry a task whose worker died; a task caught in a second death is rerun in *isolated*
mode, where the stage runs each item through :func:`call_isolated`. A segfault, ``os._exit`` or the OOM
killer then surfaces as :class:`WorkerCrashed` for that one item, which the stage records (a failure row,
a decision row) before going on with the next.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from typing import Any

from .worker import init_worker


class WorkerCrashed(RuntimeError):
    """The process running an item died (signal, ``os._exit``, out of memory); ``exitcode`` is how it ended
    (negative: the signal that killed it; see :func:`mobjaverse.tasks.watchdog.reason_for_exit`)."""

    reason = "worker_crashed"

    def __init__(self, message: str, exitcode: int | None = None):
        super().__init__(message)
        self.exitcode = exitcode


def _context():
    # fork is fast (no re-import); fall back to spawn where it does not exist
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


def _child(conn, parent_pid: int, fn: Callable[..., Any], args: tuple) -> None:
    init_worker(parent_pid)
    try:
        out = (True, fn(*args))
    except BaseException as e:  # noqa: BLE001  handed to the parent, which raises it
        out = (False, e)
    try:
        conn.send(out)
    except Exception as e:  # an unpicklable result or error
        conn.send(
            (
                False,
                RuntimeError(
                    f"the isolated item's {'result' if out[0] else 'error'} could not be sent "
                    f"back: {type(e).__name__}: {e}"
                ),
            )
        )
    conn.close()


def call_isolated(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` in a fresh child process; raises :class:`WorkerCrashed` (with the child's exit code) when
    that process dies, and what ``fn`` raised when it raised."""
    import os

    ctx = _context()
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, os.getpid(), fn, args), name="isolated-item")
    proc.start()
    send.close()
    try:
        ok, value = recv.recv()
    except (EOFError, OSError):
        proc.join()
        raise WorkerCrashed(f"the process running this item died (exit code {proc.exitcode})", proc.exitcode) from None
    finally:
        recv.close()
    proc.join()
    if ok:
        return value
    raise value

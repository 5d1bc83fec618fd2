"""Per-item time and memory limits that work in any thread: the pool's workers, dask's worker threads, the driver.

:func:`guard` wraps one item's work (one file read). Two mechanisms stop an item that runs past its limits:

* **time**: in a process's main thread, SIGALRM raises :class:`ReadTimeout` at the deadline (as before); in
  any other thread (dask.distributed runs tasks in worker threads) a watchdog thread raises it into the
  reading thread with ``PyThreadState_SetAsyncExc``, and again every second while the item keeps running.
* **memory**: the watchdog samples the process's resident set every :data:`POLL_S` seconds; once it has grown
  by more than the item's allowance since the item started, :class:`MemoryLimitExceeded` is raised into the
  item's thread. Resident memory is what the machine pays, unlike an address-space cap (``RLIMIT_AS`` or
  ``RLIMIT_DATA``), which counts what allocators and thread stacks merely reserve (see docs/security.md).

Both exceptions land at the item's next Python bytecode: a pure-Python or numpy reader stops within a poll. An
item that went past a limit and still ended otherwise (the exception landed where something swallowed it) gets
the limit's exception at the end of the block all the same, so the verdict does not depend on timing.
A single long C call (one giant allocation being filled, a blocking system call, a C++ parser) cannot be
interrupted that way. For that case, a process that may be sacrificed (a pool or isolated worker, a dask
worker process: :func:`allow_exit`) exits with :data:`OOM_EXIT` or :data:`TIMEOUT_EXIT` once the item is
:data:`GRACE_S` seconds past its limit; the driver maps those codes back to ``out_of_memory`` / ``timeout``
for that item only (:func:`reason_for_exit`). The driver itself is never exited.

Memory is per process: with several reading threads in one process (a dask worker with more than one
thread, or ``processes=False``) the growth since an item started may be a neighbour's. An item stopped over its
allowance while other items with an allowance ran beside it gets :class:`SharedMemoryLimitExceeded` (a
:class:`MemoryLimitExceeded`): the caller reruns it with ``guard(..., alone=True)``, which waits until no other
item with an allowance runs in the process and holds new ones back meanwhile, so the verdict of the rerun is
that item's own. One reader per process (the pool, dask's default here) is exact from the start.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass

log = logging.getLogger(__name__)

#: how often the watchdog samples the resident set while an item with a memory allowance runs
POLL_S = 0.05
#: seconds an item may run past a limit, after the exception was raised into it, before its process exits
GRACE_S = 10.0
#: exit codes of a worker process that ended itself over an item's limit
OOM_EXIT = 86
TIMEOUT_EXIT = 87


class ReadTimeout(BaseException):
    """Raised into an item that ran past its time (a BaseException, so no reader's ``except Exception`` eats it)."""


class MemoryLimitExceeded(BaseException):
    """Raised into an item whose process grew past the item's memory allowance."""


class SharedMemoryLimitExceeded(MemoryLimitExceeded):
    """The process grew past an item's allowance while other items with an allowance ran beside it: the growth
    may be theirs. Rerun the item with ``guard(..., alone=True)`` for a verdict of its own."""


def reason_for_exit(exitcode: int | None) -> str | None:
    """The failure reason of an item whose worker ended with ``exitcode`` (None: a crash like any other)."""
    return {OOM_EXIT: "out_of_memory", TIMEOUT_EXIT: "timeout"}.get(exitcode)


_exit_allowed = False


def allow_exit(allowed: bool = True) -> None:
    """Let the watchdog end this process when an item cannot be interrupted (worker processes only)."""
    global _exit_allowed
    _exit_allowed = allowed


def raise_in_thread(thread_id: int, exc: type[BaseException] | None) -> bool:
    """Raise ``exc`` in the thread ``thread_id`` at its next bytecode (None clears one not yet raised)."""
    n = ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(thread_id), ctypes.py_object(exc) if exc is not None else None
    )
    if n > 1:  # cannot happen for a valid id; undo rather than hit several threads
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_id), None)
        return False
    return n == 1


def _rss() -> int:
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import psutil

        return psutil.Process().memory_info().rss


@dataclass
class _Watch:
    thread_id: int
    label: str
    deadline: float | None  # monotonic seconds, None: no time limit through the watchdog
    seconds: float
    rss_start: int
    allowance: int  # bytes, 0: no memory limit
    fired: float | None = None  # when an exception was last raised into the thread
    over_since: float | None = None  # when the item first went past a limit
    kind: str | None = None  # "timeout" or "memory"
    alarm: bool = False  # SIGALRM raises the timeout; the watchdog only ends the process past the grace
    shared: bool = False  # another item with an allowance ran beside it at some time during its run


class _Turns:
    """Items with a memory allowance share the process; one run ``alone`` waits for the others to finish and
    holds new ones back until it ends (waiting ``alone`` items go first, so they are never starved). A thread
    already inside a guarded item never waits for its nested ones."""

    def __init__(self):
        self.cond = threading.Condition()
        self.shared: dict[int, int] = {}  # thread id -> nesting depth
        self.alone: int | None = None  # thread id running alone
        self.alone_depth = 0
        self.waiting_alone = 0

    def enter(self, alone: bool) -> None:
        me = threading.get_ident()
        with self.cond:
            if self.alone == me:
                self.alone_depth += 1
                return
            if me in self.shared:
                if not alone:
                    self.shared[me] += 1
                    return
                raise RuntimeError("an item cannot run alone inside another guarded item of the same thread")
            if alone:
                self.waiting_alone += 1
                try:
                    self.cond.wait_for(lambda: self.alone is None and not self.shared)
                finally:
                    self.waiting_alone -= 1
                self.alone, self.alone_depth = me, 1
            else:
                self.cond.wait_for(lambda: self.alone is None and not self.waiting_alone)
                self.shared[me] = 1

    def leave(self) -> None:
        me = threading.get_ident()
        with self.cond:
            if self.alone == me:
                self.alone_depth -= 1
                if not self.alone_depth:
                    self.alone = None
            else:
                self.shared[me] -= 1
                if not self.shared[me]:
                    del self.shared[me]
            self.cond.notify_all()


def _exception_for(w: _Watch) -> type[BaseException]:
    if w.kind != "memory":
        return ReadTimeout
    return SharedMemoryLimitExceeded if w.shared else MemoryLimitExceeded


class _Watchdog:
    """One daemon thread per process, watching every guarded item."""

    def __init__(self):
        self.lock = threading.Lock()
        self.wake = threading.Condition(self.lock)
        self.watches: dict[int, _Watch] = {}
        self.ids = iter(range(1 << 62))
        self.thread: threading.Thread | None = None

    def add(self, w: _Watch) -> int:
        with self.lock:
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._run, name="item-watchdog", daemon=True)
                self.thread.start()
            token = next(self.ids)
            if w.allowance:  # items with an allowance side by side: growth may be either one's
                for other in self.watches.values():
                    if other.allowance:
                        other.shared = w.shared = True
            self.watches[token] = w
            self.wake.notify()
            return token

    def remove(self, token: int) -> _Watch | None:
        with self.lock:
            w = self.watches.pop(token, None)
            if w is not None and w.fired is not None:
                raise_in_thread(w.thread_id, None)  # one raised but not landed yet must not escape the item
            return w

    def _run(self) -> None:
        while True:
            with self.lock:
                if not self.watches:
                    self.wake.wait(1.0)
                    continue
                now = time.monotonic()
                wait = 1.0
                rss = _rss() if any(w.allowance for w in self.watches.values()) else 0
                for w in self.watches.values():
                    self._check(w, now, rss)
                    if w.allowance:
                        wait = min(wait, POLL_S)
                    if w.deadline is not None:
                        wait = min(wait, max(w.deadline - now, 0.0) + 0.001 if w.over_since is None else 1.0)
                self.wake.wait(max(wait, 0.001))

    def _check(self, w: _Watch, now: float, rss: int) -> None:
        kind = None
        if w.allowance and rss - w.rss_start > w.allowance:
            kind = "memory"
        elif w.deadline is not None and now >= w.deadline:
            kind = "timeout"
        if kind is None:
            return
        if w.over_since is None:
            w.over_since, w.kind = now, kind
            log.warning(
                "%s: past its %s; stopping it",
                w.label,
                f"{w.allowance >> 20} MB memory allowance" if kind == "memory" else f"{w.seconds:g} s limit",
            )
        if w.kind == "timeout" and w.alarm:
            pass  # SIGALRM raised it (and will again if the block returns to Python)
        elif w.fired is None or now - w.fired >= 1.0:  # again every second, in case a reader swallowed it
            raise_in_thread(w.thread_id, _exception_for(w))
            w.fired = now
        if _exit_allowed and now - w.over_since > GRACE_S:
            # straight to the file descriptor: the stuck thread may hold a logging handler's lock
            msg = f"{w.label}: still running {GRACE_S:g} s past its limit (a long C call?); ending this worker\n"
            with contextlib.suppress(OSError):
                os.write(2, msg.encode("utf-8", "replace"))
            os._exit(OOM_EXIT if w.kind == "memory" else TIMEOUT_EXIT)


_watchdog = _Watchdog()


_turns = _Turns()


def _after_fork() -> None:
    """A forked child inherits no watchdog thread and perhaps a held lock: it starts from fresh ones."""
    global _watchdog, _turns
    _watchdog = _Watchdog()
    _turns = _Turns()


os.register_at_fork(after_in_child=_after_fork)


def current_allowance() -> int:
    """The memory allowance in bytes of the innermost guarded item running in this thread (0: none).

    For a reader that does part of its work in a child process, whose growth this process's watchdog cannot
    see: it caps the child with the same allowance."""
    me = threading.get_ident()
    with _watchdog.lock:
        mine = [w.allowance for w in _watchdog.watches.values() if w.thread_id == me and w.allowance]
    return min(mine) if mine else 0


@contextlib.contextmanager
def guard(seconds: float = 0.0, memory_mb: int = 0, label: str = "item", alone: bool = False):
    """Run the block under a time limit (``seconds``, 0: none) and a resident-memory allowance (``memory_mb``
    above the process's resident set at entry, 0: none); raises :class:`ReadTimeout` or
    :class:`MemoryLimitExceeded` into the block past them (:class:`SharedMemoryLimitExceeded` when other items
    with an allowance ran beside it). ``alone``: with an allowance, wait until no other item with one runs in
    this process, and keep new ones out until the block ends."""
    seconds = float(seconds or 0)
    turns = _turns if memory_mb > 0 else None
    if turns is not None:
        turns.enter(alone)
    try:
        with _guarded(seconds, memory_mb, label):
            yield
    finally:
        if turns is not None:
            turns.leave()


@contextlib.contextmanager
def _guarded(seconds: float, memory_mb: int, label: str):
    alarm = (
        seconds > 0
        and threading.current_thread() is threading.main_thread()
        and hasattr(signal, "setitimer")
        and signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, None, signal.SIG_IGN)
    )
    token = None
    if seconds > 0 or memory_mb > 0:  # with SIGALRM too: a C call SIGALRM cannot stop ends a worker process
        deadline = time.monotonic() + seconds if seconds > 0 else None
        token = _watchdog.add(
            _Watch(
                threading.get_ident(),
                label,
                deadline,
                seconds,
                _rss() if memory_mb > 0 else 0,
                max(0, int(memory_mb)) << 20,
                alarm=alarm,
            )
        )
    old = None
    if alarm:

        def fire(signum, frame):
            raise ReadTimeout()

        old = signal.signal(signal.SIGALRM, fire)
        signal.setitimer(signal.ITIMER_REAL, seconds)
    watch = None
    late: BaseException | None = None
    try:
        yield
    except (ReadTimeout, MemoryLimitExceeded):
        raise
    except Exception as e:  # judged below: past a limit, the limit is the verdict (Ctrl-C and exits pass as they are)
        late = e
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
        if token is not None:
            watch = _watchdog.remove(token)
    if watch is not None and watch.kind is not None:
        # The item went past a limit but ended some other way: the exception raised into it landed where it was
        # swallowed (a reader's broad ``except``, a gc callback) and it ran on to a result or an error of its
        # own. The limit is still the verdict, the same on every machine whatever the item did after it.
        raise _exception_for(watch)() from late
    if late is not None:
        raise late

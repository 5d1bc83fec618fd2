"""A pool of long-lived Blender worker processes, driven from the main environment (no bpy here).

Each worker (``worker.py`` run by the Blender environment's python) imports ``bpy`` once and then handles
many assets in turn, resetting the scene between them, so the start-up cost is paid once per worker, not
per asset. Per asset the pool enforces a wall-clock timeout and a memory cap; a worker that crashes,
hangs or runs out of memory is killed and replaced, that one asset is recorded as an
:class:`IngestError` (``worker_crashed``, ``timeout``, ``out_of_memory``) and the run goes on. Blender's
own output for every asset is kept in a log file (``IngestError.log_path``).
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import queue
import select
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict
from pathlib import Path

import psutil

from ...data import ReadResult
from ..base import DEFAULT_LIMITS, IngestError, Limits, check_file, sha256_file
from ..blend_file import check_libraries
from ..references import check_references
from .convert import convert, load_output

log = logging.getLogger(__name__)


def _unlimited_address_space() -> None:
    """In the child before exec: lift an address-space cap the parent worker may carry (one set by whoever
    started it); Blender's own cap is set by the worker and the pool's memory watch."""
    import resource

    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))


WORKER_SCRIPT = Path(__file__).with_name("worker.py")
ENV_VAR = "MOBJAVERSE_BLENDER_PYTHON"
INSTALL_HINT = (
    "run `make install-blender` (bpy 5.0.1 in .venv-blender), set MOBJAVERSE_BLENDER_PYTHON, or name it "
    "in the configuration file ([blender] python = ...)"
)
#: How long a fresh worker may take to import bpy and say it is ready.
STARTUP_TIMEOUT_S = 120.0
POLL_S = 0.1


def blender_python() -> Path | None:
    """The Blender environment's python: ``$MOBJAVERSE_BLENDER_PYTHON``, else ``[blender] python`` of the user's
    configuration file (:mod:`mobjaverse.config`), else ``.venv-blender`` at the repo root or the working folder."""
    from ...config import get_path

    env = os.environ.get(ENV_VAR)
    candidates = [Path(env)] if env else []
    configured = get_path("blender", "python")
    candidates += [configured] if configured is not None else []
    candidates += [
        Path(__file__).resolve().parents[3] / ".venv-blender" / "bin" / "python",
        Path.cwd() / ".venv-blender" / "bin" / "python",
    ]
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    return None


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


def _error(reason: str, message: str, path, log_path: Path | None) -> IngestError:
    err = IngestError(reason, message, path)
    err.log_path = None if log_path is None else str(log_path)
    return err


class _Worker:
    """One Blender process and its protocol pipes."""

    def __init__(self, python: Path, memory_mb: int, test_hooks: bool, log_path: Path):
        self.log_path = log_path
        self._log = open(log_path, "ab")
        cmd = [str(python), str(WORKER_SCRIPT), "--memory-mb", str(memory_mb)] + (
            ["--test-hooks"] if test_hooks else []
        )
        t0 = time.perf_counter()
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            start_new_session=True,
            preexec_fn=_unlimited_address_space,
        )
        self._buf = b""
        self.baseline_rss = 0
        ready = self.read(STARTUP_TIMEOUT_S, None)
        if not ready or not ready.get("ready"):
            self.kill()
            raise IngestError("worker_crashed", f"Blender worker failed to start (see {log_path}): {_tail(log_path)}")
        self.startup_s = time.perf_counter() - t0
        self.baseline_rss = self._rss()
        self.jobs = 0

    def _rss(self) -> int:
        try:
            p = psutil.Process(self.proc.pid)
            return p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))
        except psutil.Error:
            return 0

    def send(self, msg: dict) -> None:
        self.proc.stdin.write((json.dumps(msg) + "\n").encode())
        self.proc.stdin.flush()

    def read(self, timeout_s: float, memory_cap: int | None) -> dict | str | None:
        """The next protocol line as a dict; ``"timeout"``/``"memory"`` when a limit is hit; None if it died."""
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return "timeout"
            ready, _, _ = select.select([fd], [], [], min(POLL_S, left))
            if ready:
                chunk = os.read(fd, 1 << 16)
                if not chunk:
                    return None
                self._buf += chunk
            elif memory_cap is not None and self._rss() > memory_cap:
                return "memory"
        line, self._buf = self._buf.split(b"\n", 1)
        try:
            msg = json.loads(line)
        except ValueError:
            return None
        return msg if isinstance(msg, dict) else None

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, 9)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()
        self._log.close()

    def close(self) -> None:
        try:
            self.send({"cmd": "quit"})
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
            self._log.close()
        except (OSError, subprocess.TimeoutExpired, ValueError):
            self.kill()


class BlenderPool:
    """Long-lived Blender workers that ingest many files, each failure costing one file.

    Args:
        workers: number of Blender processes (each uses one core most of the time).
        timeout_s: wall-clock limit per asset; a worker past it is killed and replaced.
        memory_mb: memory an asset may use on top of an idle worker (address-space limit in the worker,
            resident-set watch here).
        log_dir: where Blender's output is kept, one log per asset (a temporary folder, removed on close,
            when None).
        python: the Blender environment's python (default :func:`blender_python`).
        test_hooks: let files starting with ``MOBJAVERSE-TEST-HOOK:`` crash/hang the worker (tests only).

    Raises:
        IngestError: ``missing_dependency`` when no Blender environment is found.
    """

    def __init__(
        self,
        workers: int = 2,
        timeout_s: float = 120.0,
        memory_mb: int = 4096,
        log_dir: str | os.PathLike | None = None,
        python: str | os.PathLike | None = None,
        test_hooks: bool = False,
    ):
        found = Path(python) if python is not None else blender_python()
        if found is None or not found.is_file():
            raise IngestError("missing_dependency", f"no Blender environment: {INSTALL_HINT}")
        self.python = found
        self.workers = max(1, int(workers))
        self.timeout_s = float(timeout_s)
        self.memory_mb = int(memory_mb)
        self.test_hooks = test_hooks
        self._tmp = Path(tempfile.mkdtemp(prefix="mobjaverse-blender-"))
        self.log_dir = Path(log_dir) if log_dir is not None else self._tmp / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._slots: list[_Worker | None] = [None] * self.workers
        self._seq = itertools.count()
        self._lock = threading.Lock()
        #: start-up seconds of every worker started, and per-asset seconds (for the benchmark)
        self.startup_times: list[float] = []
        self.asset_times: list[float] = []

    def __enter__(self) -> BlenderPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for i, w in enumerate(self._slots):
            if w is not None:
                w.close()
                self._slots[i] = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def _worker(self, slot: int) -> _Worker:
        w = self._slots[slot]
        if w is None or w.proc.poll() is not None:
            log_path = self.log_dir / f"worker{slot}-{os.getpid()}-{time.monotonic_ns()}.log"
            w = _Worker(self.python, self.memory_mb, self.test_hooks, log_path)
            self._slots[slot] = w
            with self._lock:
                self.startup_times.append(w.startup_s)
        return w

    def _retire(self, slot: int, kill: bool) -> None:
        w = self._slots[slot]
        if w is not None:
            w.kill() if kill else w.close()
            self._slots[slot] = None

    def ingest_one(self, slot: int, path: Path, fps: float, limits: Limits) -> ReadResult:
        """Run one file through the worker in ``slot``; raises IngestError for any failure."""
        check_file(path, limits)
        check_references(path, limits)  # before Blender's importer follows them on its own
        # a .blend's linked libraries: Blender opens them as it loads the file, so they are checked here first
        libraries = check_libraries(path, limits) if path.suffix.lower() == ".blend" else None
        sha = sha256_file(path)
        seq = next(self._seq)
        # the log's own name is plain UTF-8 (a file name's other bytes as \xNN), so a row can record it
        log_path = self.log_dir / f"{seq:06d}_{os.fsencode(path.name).decode('utf-8', 'backslashreplace')}.log"
        out = self._tmp / f"{seq:06d}.npz"
        w = self._worker(slot)
        job = {
            "seq": seq,
            "path": str(path.resolve()),
            "fps": float(fps),
            "out": str(out),
            "log": str(log_path),
            "limits": {k: v for k, v in asdict(limits).items() if k.startswith("max_")},
        }
        t0 = time.perf_counter()
        try:
            w.send(job)
        except OSError:
            self._retire(slot, kill=True)
            raise _error("worker_crashed", "Blender worker died before taking the job", path, log_path) from None
        cap = w.baseline_rss + self.memory_mb * (1 << 20) if self.memory_mb > 0 else None
        msg = w.read(self.timeout_s, cap)
        if not isinstance(msg, dict):
            self._retire(slot, kill=True)
            if msg == "timeout":
                raise _error("timeout", f"Blender took longer than {self.timeout_s:g} s", path, log_path)
            if msg == "memory":
                raise _error("out_of_memory", f"Blender used more than {self.memory_mb} MB", path, log_path)
            code = w.proc.returncode
            raise _error("worker_crashed", f"Blender worker died (exit {code}): {_tail(log_path)}", path, log_path)
        with self._lock:
            self.asset_times.append(time.perf_counter() - t0)
        w.jobs += 1
        if msg.get("restart"):
            self._retire(slot, kill=False)
        if msg.get("seq") != seq:
            self._retire(slot, kill=True)
            raise _error("bad_worker_output", f"worker answered job {msg.get('seq')} for job {seq}", path, log_path)
        if not msg.get("ok"):
            reason = str(msg.get("reason", "extract_failed"))
            raise _error(reason, str(msg.get("message", "")), path, log_path)
        if not out.is_file():
            raise _error("bad_worker_output", "worker reported success but wrote no output", path, log_path)
        try:
            arrays, meta = load_output(out)
        finally:
            out.unlink(missing_ok=True)
        try:
            result = convert(arrays, meta, path, sha, fps, limits)
            if libraries is not None:
                result.warnings.extend(libraries.warnings())
            return result
        except IngestError as e:
            raise _error(e.reason, e.message, path, log_path) from None
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise _error("bad_worker_output", f"{type(e).__name__}: {e}", path, log_path) from None

    def imap(
        self, paths: Iterable[str | os.PathLike], fps: float = 30.0, limits: Limits = DEFAULT_LIMITS
    ) -> Iterator[tuple[Path, ReadResult | IngestError]]:
        """Ingest ``paths`` on the pool's workers; yields ``(path, result or error)`` in completion order."""
        jobs: queue.Queue = queue.Queue()
        count = 0
        for p in paths:
            jobs.put(Path(p))
            count += 1
        results: queue.Queue = queue.Queue()
        stop = threading.Event()

        def run(slot: int) -> None:
            while not stop.is_set():
                try:
                    path = jobs.get_nowait()
                except queue.Empty:
                    return
                try:
                    results.put((path, self.ingest_one(slot, path, fps, limits)))
                except IngestError as e:
                    if getattr(e, "path", None) is None:
                        e = _error(e.reason, e.message, path, getattr(e, "log_path", None))
                    results.put((path, e))
                except Exception as e:  # noqa: BLE001  a bug here must not stop the other files
                    log.exception("Blender pool failed on %s", path)
                    results.put((path, _error("extract_failed", f"{type(e).__name__}: {e}", path, None)))

        threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(min(self.workers, count))]
        for t in threads:
            t.start()
        try:
            for _ in range(count):
                yield results.get()
        finally:
            stop.set()
            for t in threads:
                t.join()

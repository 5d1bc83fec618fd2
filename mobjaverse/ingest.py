"""Batch ingest: files and folders in, clip / asset / failures shards out, resumable by task.

Work is split deterministically into tasks of ``task_size`` files (sorted paths, native and USD files first,
then Blender files). Each task writes its own shards (``clips/task-00007-00000.parquet`` ...) and, last, a
completion marker ``_tasks/task-00007.done``. A rerun skips completed tasks and redoes the others after
removing their partial shards, so a killed run loses at most the tasks in flight and never duplicates a row.
Native readers run in a process pool; Blender files go through :class:`~mobjaverse.readers.blender.BlenderPool`
(long-lived Blender workers with per-asset timeouts). One bad file gives one failure row, never a stopped run.
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from . import records
from .data import InvalidData, ReadResult
from .readers import READERS, engine_for, read_file
from .readers.base import DEFAULT_LIMITS, IngestError, Limits, sha256_file
from .shards import ShardReader, ShardWriter, shard_files
from .units import unit_override

log = logging.getLogger(__name__)

TASKS_DIR = "_tasks"
TABLES = ("clips", "assets", "failures")


def collect_files(paths: Iterable[str | os.PathLike], engine: str = "auto") -> list[Path]:
    """Every ingestible file under ``paths`` (files taken as given, folders searched recursively), sorted, unique.

    Hidden files and folders are skipped. With ``engine="blender"``, glTF and BVH files are routed to Blender.
    """
    found: set[Path] = set()
    for p in map(Path, paths):
        if p.is_dir():
            for f in p.rglob("*"):
                rel = f.relative_to(p).parts
                if f.is_file() and f.suffix.lower() in READERS and not any(s.startswith(".") for s in rel):
                    found.add(f)
        elif p.exists():
            found.add(p)
        else:
            raise FileNotFoundError(f"{p}: no such file or folder")
    return sorted(found, key=lambda f: (engine_rank(f, engine), str(f)))


def engine_rank(path: Path, engine: str = "auto") -> int:
    try:
        return 1 if engine_for(path, engine) == "blender" else 0
    except IngestError:
        return 0  # fails fast in a native task, with its reason


@dataclass
class Task:
    index: int
    files: list[Path]
    blender: bool


@dataclass
class IngestOptions:
    fps: float = 30.0
    engine: str = "auto"
    licence: str | None = None
    limits: Limits = DEFAULT_LIMITS
    blender_timeout_s: float = 300.0
    blender_memory_mb: int = 4096
    units: tuple[tuple[str, str], ...] = ()  # (pattern, unit) overrides, see mobjaverse.units


@dataclass
class IngestSummary:
    """Totals over the whole output folder (all tasks, including those of earlier runs)."""

    files: int = 0
    assets: int = 0
    clips: int = 0
    frames: int = 0
    unique_topologies: int = 0
    joints_min: int = 0
    joints_max: int = 0
    failures: Counter = field(default_factory=Counter)
    formats: Counter = field(default_factory=Counter)
    tasks_skipped: int = 0

    def table(self) -> str:
        """The summary as a plain-text table."""
        rows = [
            ("files", self.files),
            ("assets", self.assets),
            ("clips", self.clips),
            ("frames", self.frames),
            ("joints per clip", f"{self.joints_min}-{self.joints_max}" if self.clips else "-"),
            ("unique topologies", self.unique_topologies),
            ("failures", sum(self.failures.values())),
        ]
        rows += [(f"  {r}", n) for r, n in sorted(self.failures.items(), key=lambda kv: (-kv[1], kv[0]))]
        rows += [(f"clips from {f}", n) for f, n in sorted(self.formats.items())]
        w = max(len(str(k)) for k, _ in rows)
        return "\n".join(f"{str(k):<{w}}  {v}" for k, v in rows)


def make_tasks(files: list[Path], task_size: int, engine: str = "auto") -> list[Task]:
    """Deterministic tasks; a task never mixes Blender and native files."""
    tasks: list[Task] = []
    for blender in (False, True):
        group = [f for f in files if (engine_rank(f, engine) == 1) == blender]
        for k in range(0, len(group), task_size):
            tasks.append(Task(len(tasks), group[k : k + task_size], blender))
    return tasks


def _failure_row(path: Path, err: IngestError | InvalidData | Exception, options: IngestOptions) -> dict:
    reason = getattr(err, "reason", None) or "reader_error"
    message = getattr(err, "message", None) or f"{type(err).__name__}: {err}"
    ext = path.suffix.lower().lstrip(".") or "unknown"
    try:
        fmt = f"blender:{ext}" if engine_for(path, options.engine) == "blender" else ext
    except IngestError:
        fmt = ext
    try:
        sha = sha256_file(path)
    except OSError:
        sha = None
    return {"source_path": str(path), "source_format": fmt, "reason": reason, "message": message, "sha256": sha,
            "log_path": getattr(err, "log_path", None)}  # fmt: skip


def _with_licence(result: ReadResult, licence: str | None) -> ReadResult:
    """Apply a default licence to rows whose reader found none; carry reader warnings into clip metadata."""
    import dataclasses

    def fix(prov):
        return prov if prov.licence or not licence else dataclasses.replace(prov, licence=licence)

    assets = [dataclasses.replace(a, provenance=fix(a.provenance)) for a in result.assets]
    clips = [c.replace(provenance=fix(c.provenance), meta_update={"warnings": list(result.warnings)})
             if result.warnings else c.replace(provenance=fix(c.provenance)) for c in result.clips]  # fmt: skip
    return ReadResult(assets, clips, list(result.warnings))


class _TaskOutput:
    """The three writers of one task, opened lazily and committed together with the marker."""

    def __init__(self, out: Path, task: Task):
        self.out, self.task = out, task
        prefix = f"task-{task.index:05d}"
        self.writers = {t: ShardWriter(out, t, prefix=prefix) for t in TABLES}

    def add(self, path: Path, result: ReadResult | BaseException, options: IngestOptions) -> None:
        if isinstance(result, BaseException):
            log.warning("%s", result if getattr(result, "path", None) else f"{path}: {result}")
            self.writers["failures"].write(_failure_row(path, result, options))
            return
        result = _with_licence(result, options.licence)
        try:
            rows_a = [records.asset_to_row(a) for a in result.assets]
            rows_c = [records.clip_to_row(c) for c in result.clips]
        except (InvalidData, ValueError, TypeError) as e:
            self.writers["failures"].write(_failure_row(path, e, options))
            return
        for w in result.warnings:
            log.info("%s: %s", path, w)
        self.writers["assets"].write_many(rows_a)
        self.writers["clips"].write_many(rows_c)

    def commit(self) -> None:
        for w in self.writers.values():
            w.close()
        marker = self.out / TASKS_DIR / f"task-{self.task.index:05d}.done"
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(json.dumps({"files": [str(f) for f in self.task.files]}))
        os.replace(tmp, marker)

    def abort(self) -> None:
        for w in self.writers.values():
            w.abort()


def _read_one(path: Path, options: IngestOptions) -> ReadResult | BaseException:
    try:
        unit = unit_override(path, options.units) if options.engine != "blender" else None
        extra = {} if unit is None else {"units": unit}
        return read_file(path, fps=options.fps, engine=options.engine, limits=options.limits, **extra)
    except (IngestError, InvalidData) as e:
        return e
    except MemoryError:
        return IngestError("out_of_memory", "reader ran out of memory", path)
    except Exception as e:  # a reader bug must cost one file, not the run
        log.exception("%s: unexpected reader error", path)
        return IngestError("reader_error", f"{type(e).__name__}: {e}", path)


def run_native_task(out: Path, task: Task, options: IngestOptions) -> int:
    """Read and write one task of native/USD files (runs in a pool worker). Returns the number of files."""
    logging.getLogger("pygltflib").setLevel(logging.ERROR)
    output = _TaskOutput(out, task)
    try:
        for path in task.files:
            output.add(path, _read_one(path, options), options)
        output.commit()
    except BaseException:
        output.abort()
        raise
    return len(task.files)


def _clear_partial(out: Path, task: Task) -> None:
    prefix = f"task-{task.index:05d}-"
    for t in TABLES:
        d = out / t
        if d.is_dir():
            for f in d.iterdir():
                if f.name.startswith(prefix) or f.name.startswith("." + prefix):
                    f.unlink()


def _done(out: Path, task: Task) -> bool:
    m = out / TASKS_DIR / f"task-{task.index:05d}.done"
    if not m.is_file():
        return False
    try:
        return json.loads(m.read_text())["files"] == [str(f) for f in task.files]
    except (ValueError, KeyError):
        return False


def ingest(paths: Iterable[str | os.PathLike], out: str | os.PathLike, *, workers: int = 1, task_size: int = 32,
           options: IngestOptions | None = None, progress: bool = True) -> IngestSummary:  # fmt: skip
    """Ingest ``paths`` into the dataset folder ``out`` and return the summary.

    Rerunning with the same inputs resumes: completed tasks are skipped. Different inputs into the same
    folder are refused (the task plan would not match), unless the folder is emptied first.
    """
    options = options or IngestOptions()
    out = Path(out)
    files = collect_files(paths, options.engine)
    tasks = make_tasks(files, task_size, options.engine)
    (out / TASKS_DIR).mkdir(parents=True, exist_ok=True)
    _check_plan(out, files, task_size, options)
    todo = [t for t in tasks if not _done(out, t)]
    skipped = len(tasks) - len(todo)
    for t in todo:
        _clear_partial(out, t)
    bar = tqdm(total=sum(len(t.files) for t in todo), unit="file", desc="ingest", disable=not progress)
    native = [t for t in todo if not t.blender]
    blender = [t for t in todo if t.blender]
    if native:
        _run_native_tasks(out, native, options, workers, bar)
    if blender:
        _run_blender_tasks(out, blender, options, workers, bar)
    bar.close()
    summary = summarise(out)
    summary.tasks_skipped = skipped
    return summary


def _run_native_tasks(out: Path, tasks: list[Task], options: IngestOptions, workers: int, bar) -> None:
    """Run native tasks in a process pool; a task that keeps breaking the pool is rerun file by file in isolation.

    A reader that crashes its process (a segfault in a C extension on a hostile file) breaks the pool; the
    tasks in flight are retried in a fresh pool, and a task caught in a second break is run one file per
    fresh process, so only the offending file is lost (``worker_crashed``). ``workers=0`` runs in-process.
    """
    if workers <= 0:
        for t in tasks:
            bar.update(run_native_task(out, t, options))
        return
    attempts: Counter = Counter()
    pending = list(tasks)
    while pending:
        for t in [t for t in pending if attempts[t.index] >= 2]:
            _run_isolated_task(out, t, options)
            bar.update(len(t.files))
        pending = [t for t in pending if attempts[t.index] < 2]
        if not pending:
            break
        retry = []
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(run_native_task, out, t, options): t for t in pending}
            for fut in as_completed(futures):
                t = futures[fut]
                try:
                    bar.update(fut.result())
                except BrokenProcessPool:
                    attempts[t.index] += 1
                    retry.append(t)
        if retry:
            log.warning("a reader process died; retrying %d task(s)", len(retry))
            for t in retry:
                _clear_partial(out, t)
        pending = sorted(retry, key=lambda t: t.index)


def _run_isolated_task(out: Path, task: Task, options: IngestOptions) -> None:
    output = _TaskOutput(out, task)
    try:
        for path in task.files:
            with ProcessPoolExecutor(max_workers=1) as one:
                try:
                    result = one.submit(_read_one, path, options).result()
                except BrokenProcessPool:
                    result = IngestError("worker_crashed", "the reader process died on this file", path)
            output.add(path, result, options)
        output.commit()
    except BaseException:
        output.abort()
        raise


def _run_blender_tasks(out: Path, tasks: list[Task], options: IngestOptions, workers: int, bar) -> None:
    try:
        from .readers.blender import BlenderPool
    except ImportError as e:
        err = IngestError("missing_dependency", f"the Blender reader is unavailable ({e}); run `make install-blender`")
        for t in tasks:
            output = _TaskOutput(out, t)
            for f in t.files:
                output.add(f, IngestError(err.reason, err.message, f), options)
                bar.update(1)
            output.commit()
        return
    log_dir = out / "logs" / "blender"
    log_dir.mkdir(parents=True, exist_ok=True)
    with BlenderPool(workers=max(1, workers), timeout_s=options.blender_timeout_s,
                     memory_mb=options.blender_memory_mb, log_dir=log_dir) as pool:  # fmt: skip
        for t in tasks:
            output = _TaskOutput(out, t)
            results: dict[Path, object] = {}
            try:
                for path, res in pool.imap(t.files, fps=options.fps):
                    results[Path(path)] = res
                    bar.update(1)
                for f in t.files:  # deterministic order within the task
                    output.add(f, results.get(f, IngestError("worker_crashed", "no result returned", f)), options)
                output.commit()
            except BaseException:
                output.abort()
                raise


def _check_plan(out: Path, files: list[Path], task_size: int, options: IngestOptions) -> None:
    plan = out / TASKS_DIR / "plan.json"
    current = {"files": [str(f) for f in files], "task_size": task_size, "fps": options.fps, "engine": options.engine}
    if plan.is_file():
        previous = json.loads(plan.read_text())
        if previous != current:
            raise ValueError(f"{out} holds an ingest of other inputs or options; use an empty folder "
                             f"(or the same inputs and options to resume)")  # fmt: skip
        return
    tmp = plan.with_suffix(".tmp")
    tmp.write_text(json.dumps(current))
    os.replace(tmp, plan)


def summarise(out: str | os.PathLike) -> IngestSummary:
    """Totals over the finished shards in ``out`` (streams columns, never the motion arrays)."""
    out = Path(out)
    s = IngestSummary()
    plan = out / TASKS_DIR / "plan.json"
    if plan.is_file():
        s.files = len(json.loads(plan.read_text())["files"])
    if shard_files(out, "clips"):
        r = ShardReader(out, "clips")
        nj = r.read_column("num_joints").to_pylist()
        s.clips = len(nj)
        s.frames = int(sum(r.read_column("num_frames").to_pylist()))
        s.unique_topologies = len(set(r.read_column("topology_hash").to_pylist()))
        s.joints_min, s.joints_max = (min(nj), max(nj)) if nj else (0, 0)
        s.formats = Counter(r.read_column("source_format").to_pylist())
    if shard_files(out, "assets"):
        s.assets = len(ShardReader(out, "assets"))
    if shard_files(out, "failures"):
        s.failures = Counter(ShardReader(out, "failures").read_column("reason").to_pylist())
    return s


def iter_failures(out: str | os.PathLike) -> Iterator[dict]:
    """The failure rows of an ingest folder."""
    if shard_files(out, "failures"):
        yield from ShardReader(out, "failures")

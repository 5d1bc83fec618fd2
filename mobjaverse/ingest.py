"""Batch ingest: files and folders in, clip / asset / failures shards out, resumable by task.

Work is split deterministically into tasks of ``task_size`` files (sorted paths, native and USD files first,
then Blender files). Each task writes its own shards (``clips/task-00007-00000.parquet`` ...) and, last, a
completion marker ``00_ingest/_done/task-00007.json`` listing them with sizes and checksums; the inputs and
options are recorded once in ``00_ingest/_config.json`` (:mod:`mobjaverse_schemas.layout`). Ingest is the first stage
of the task framework that curation uses too (:mod:`mobjaverse.tasks`): the same plan check, markers, atomic
writes, resume, executors (a local process pool or dask.distributed) and crash isolation (a file that kills
its process costs that file only: a ``worker_crashed`` failure row). Blender files go through one
:class:`~mobjaverse.readers.blender.BlenderPool` per executor worker, started once per worker, never per file.
One bad file gives one failure row, never a stopped run.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from tqdm import tqdm

from mobjaverse_schemas import layout

from . import records, storage
from .data import InvalidData, ReadResult
from .ingest_plan import (  # noqa: F401 (re-exported)
    Task,
    collect_files,
    engine_rank,
    find_duplicates,
    gather_inputs,
    input_roots,
    lossless_name,
    make_tasks,
    name_bytes,
    plan_record,
    printable,
)
from .readers import engine_for, read_file
from .readers.base import DEFAULT_LIMITS, IngestError, Limits, sha256_file
from .shards import ShardReader, read_columns, shard_files
from .tasks import (
    Executor,
    Output,
    PlanMismatch,
    TaskSink,
    TaskStage,
    WorkerCrashed,
    call_isolated,
    check_plan,
    make_executor,
    worker,
)
from .tasks.atomic import remove_stale_tmp
from .tasks.remote import RemoteMirror
from .tasks.stage import is_done, run_stage
from .tasks.watchdog import MemoryLimitExceeded, ReadTimeout, SharedMemoryLimitExceeded, guard, reason_for_exit
from .units import unit_override

log = logging.getLogger(__name__)

TABLES = layout.INGEST_TABLES


@dataclass
class IngestOptions:
    fps: float = 30.0
    engine: str = "auto"
    licence: str | None = None
    limits: Limits = DEFAULT_LIMITS
    blender_timeout_s: float = 300.0
    blender_memory_mb: int = 4096
    units: tuple[tuple[str, str], ...] = ()  # (pattern, unit) overrides, see mobjaverse.units
    #: seconds a native reader may spend on one file (0: no limit); past it the file fails as ``timeout``. In any
    #: thread: SIGALRM in a process's main thread, the watchdog of :mod:`mobjaverse.tasks.watchdog` elsewhere
    #: (dask's worker threads)
    native_timeout_s: float = 300.0
    #: resident memory a native reader may add to its process while it reads one file, in MB (0: no limit); past
    #: it the file fails as ``out_of_memory``. A resident-set watchdog, not an address-space cap, so it is on by
    #: default without failing libraries that reserve address space (pyarrow, s3fs, torch); see docs/security.md
    native_memory_mb: int = 4096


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


def _failure_row(path: Path | str, err: IngestError | InvalidData | Exception, options: IngestOptions) -> dict:
    reason = getattr(err, "reason", None) or "reader_error"
    message = printable(getattr(err, "message", None) or f"{type(err).__name__}: {err}")
    ext = PurePosixPath(str(path)).suffix.lower().lstrip(".") or "unknown"
    try:
        fmt = f"blender:{ext}" if engine_for(path, options.engine) == "blender" else ext
    except IngestError:
        fmt = ext
    sha = getattr(err, "sha256", None)
    never_open = ("symlink_escape", "not_a_file", "symlink_loop")
    if sha is None and isinstance(path, Path) and reason not in never_open and path.is_file():
        try:
            sha = sha256_file(path)
        except OSError:
            sha = None
    return {
        "source_path": lossless_name(str(path)),
        "source_format": fmt,
        "reason": reason,
        "message": message,
        "sha256": sha,
        "log_path": None if getattr(err, "log_path", None) is None else printable(str(err.log_path)),
    }


def _with_licence(result: ReadResult, licence: str | None) -> ReadResult:
    """Apply a default licence to rows whose reader found none; carry reader warnings into clip metadata."""
    import dataclasses

    def fix(prov):
        return prov if prov.licence or not licence else dataclasses.replace(prov, licence=licence)

    assets = [dataclasses.replace(a, provenance=fix(a.provenance)) for a in result.assets]
    clips = [
        c.replace(provenance=fix(c.provenance), meta_update={"warnings": list(result.warnings)})
        if result.warnings
        else c.replace(provenance=fix(c.provenance))
        for c in result.clips
    ]
    return ReadResult(assets, clips, list(result.warnings))


@dataclass
class IngestStage(TaskStage):
    """Ingest as the first stage of the task framework (:mod:`mobjaverse.tasks`): files in, three tables out.

    A task of native files reads each file in the executor's worker (or, in isolated mode, one process per
    file); a task of Blender files goes through the worker's own :class:`~mobjaverse.readers.blender.BlenderPool`,
    started once per executor worker and kept for every later task it runs.
    """

    out: Path
    options: IngestOptions
    #: where the output really goes when it is on object storage (``out`` is then the local staging folder)
    remote: str | None = None
    name = "ingest"

    def check(self, task: Task) -> dict | None:
        if self.remote is None:
            return super().check(task)
        return RemoteMirror(self.remote, self.out).check(self.marker(task), self.task_id(task))

    def root(self) -> Path:
        return self.out

    def outputs(self, task: Task) -> list[Output]:
        return [Output(t, layout.table_dir(self.out, t), layout.task_name(task.index)) for t in TABLES]

    def marker(self, task: Task) -> Path:
        return layout.marker_path(layout.ingest_stage_dir(self.out), layout.task_name(task.index))

    def task_id(self, task: Task) -> dict:
        return {"index": task.index, "files": [str(f) for f in task.files], "blender": task.blender}

    def execute(self, task: Task, sink: TaskSink, isolate: bool) -> dict:
        logging.getLogger("pygltflib").setLevel(logging.ERROR)
        dups = task.duplicates or {}
        to_read = [f for f in task.files if str(f) not in dups]  # a second copy of the same bytes is not read
        if task.blender:
            results = self._read_blender(to_read)
        elif isolate:
            results = (_read_isolated(path, self.options) for path in to_read)
        else:
            results = (_read_one(path, self.options) for path in to_read)
        counts: Counter = Counter()
        names = task.names or [None] * len(task.files)
        infos = task.info or [None] * len(task.files)
        read = iter(results)
        for path, name, info in zip(task.files, names, infos, strict=True):
            if str(path) in dups:
                result = IngestError(
                    "duplicate_file", f"the same bytes as {dups[str(path)]}, ingested under that name", path
                )
            else:
                result = next(read)
            counts[self._add(sink, path, result, name, info)] += 1
        return {"counts": dict(sorted(counts.items()))}

    def _read_blender(self, files: list[Path]) -> Iterator[ReadResult | BaseException]:
        try:
            from .readers.blender import BlenderPool
        except ImportError as e:
            msg = f"the Blender reader is unavailable ({e}); run `make install-blender`"
            for f in files:
                yield IngestError("missing_dependency", msg, f)
            return
        o = self.options
        log_dir = layout.logs_dir(self.out, "blender")
        key = ("blender", o.blender_timeout_s, o.blender_memory_mb, str(log_dir))

        def start() -> BlenderPool:
            log_dir.mkdir(parents=True, exist_ok=True)
            return BlenderPool(
                workers=1, timeout_s=o.blender_timeout_s, memory_mb=o.blender_memory_mb, log_dir=log_dir
            )

        try:
            pool = worker.resource(key, start)
        except IngestError as e:
            for f in files:
                yield IngestError(e.reason, e.message, f)
            return

        def one(f: Path) -> ReadResult | BaseException:
            try:
                return pool.ingest_one(0, f, o.fps, o.limits)
            except (IngestError, InvalidData) as e:
                return e
            except Exception as e:  # the pool's own bug must cost one file, not the run
                log.exception("%s: unexpected Blender pool error", f)
                return IngestError("reader_error", f"{type(e).__name__}: {e}", f)

        for f in files:
            yield _via_local_copy(f, one, o.limits) if isinstance(f, str) else one(f)

    def _add(
        self,
        sink: TaskSink,
        path: Path,
        result: ReadResult | BaseException,
        name: str | None = None,
        info: dict | None = None,
    ) -> str:
        options = self.options
        name = name or lossless_name(str(path))  # task names are already escaped
        if isinstance(result, BaseException):
            log.warning("%s", result if getattr(result, "path", None) else f"{path}: {result}")
            row = {**_failure_row(path, result, options), "source_path": name}
            sink.write("failures", row)
            return row["reason"]
        result = _with_source(result, name, info, path)
        result = _with_licence(result, options.licence)
        try:
            # names a reader took from the file name (a BVH clip's) or from inside the file may hold bytes that
            # are not UTF-8: escaped, so that one odd name never fails the task's shard
            rows_a = [_printable_row(records.asset_to_row(a)) for a in result.assets]
            rows_c = [_printable_row(records.clip_to_row(c)) for c in result.clips]
        except (InvalidData, ValueError, TypeError) as e:
            row = {**_failure_row(path, e, options), "source_path": name}
            sink.write("failures", row)
            return row["reason"]
        for w in result.warnings:
            log.info("%s: %s", path, w)
        sink.write_many("assets", rows_a)
        sink.write_many("clips", rows_c)
        return "ok"


def _printable_row(value):
    """``value`` (a row, or a value in one) with every string made :func:`printable`; binary columns untouched."""
    if isinstance(value, str):
        return printable(value)
    if isinstance(value, dict):
        return {k: _printable_row(v) for k, v in value.items()}
    if isinstance(value, list | tuple) and value and isinstance(value[0], str | list | dict | tuple):
        return [_printable_row(v) for v in value]
    return value


def _read_one(path: Path | str, options: IngestOptions) -> ReadResult | BaseException:
    if isinstance(path, str):  # a URL: read a local copy, report the URL
        return _via_local_copy(path, lambda local: _read_one(local, options), options.limits)
    try:
        unit = unit_override(path, options.units) if options.engine != "blender" else None
        extra = {} if unit is None else {"units": unit}

        def read(alone: bool) -> ReadResult:
            with guard(options.native_timeout_s, options.native_memory_mb, label=str(path), alone=alone):
                return read_file(path, fps=options.fps, engine=options.engine, limits=options.limits, **extra)

        try:
            return read(alone=False)
        except SharedMemoryLimitExceeded:  # other readers grew the process too: the verdict comes from a rerun alone
            log.info("%s: over its memory allowance beside other readers; reading it again alone", path)
        return read(alone=True)  # outside the handler: the first try's frames (and what they held) are freed
    except ReadTimeout:
        return IngestError("timeout", f"the reader took longer than {options.native_timeout_s:g} s", path)
    except MemoryLimitExceeded:
        return IngestError(
            "out_of_memory", f"the reader grew its process by more than {options.native_memory_mb} MB", path
        )
    except (IngestError, InvalidData) as e:
        return e
    except MemoryError:
        return IngestError("out_of_memory", "reader ran out of memory", path)
    except Exception as e:  # a reader bug must cost one file, not the run
        log.exception("%s: unexpected reader error", path)
        return IngestError("reader_error", f"{type(e).__name__}: {e}", path)


def time_limit(seconds: float):
    """Interrupt the block after ``seconds`` with :class:`ReadTimeout`, in any thread (see
    :func:`mobjaverse.tasks.watchdog.guard`)."""
    return guard(seconds)


def _via_local_copy(url: str, read, limits: Limits = DEFAULT_LIMITS) -> ReadResult | BaseException:
    """``read(local file)`` on a download of ``url`` (with the buffers and images a glTF names beside it, see
    :mod:`mobjaverse.remote_input`); rows and errors name the URL, not the temporary copy."""
    from .remote_input import fetch_input

    try:
        with fetch_input(url, limits) as local:
            result = read(local)
            sha = sha256_file(local)
    except IngestError as e:
        return IngestError(e.reason, e.message, url)
    except (OSError, ImportError, ValueError) as e:
        return IngestError("fetch_failed", f"{type(e).__name__}: {e}", url)
    if isinstance(result, BaseException):
        err = IngestError(
            getattr(result, "reason", None) or "reader_error",
            getattr(result, "message", None) or f"{type(result).__name__}: {result}",
            url,
        )
        err.log_path, err.sha256 = getattr(result, "log_path", None), sha
        return err
    return _with_source(result, url)


def _source_place(info: dict | None) -> PurePosixPath | None:
    """Where a manifest row's file came from (its ``source_url``'s path), when it says so."""
    from urllib.parse import unquote, urlsplit

    url = (info or {}).get("source_url")
    if not url:
        return None
    place = PurePosixPath(unquote(urlsplit(url).path if "://" in url else url))
    return place if place.name else None


def _source_clip_name(name: str, local: Path | str | None, origin: PurePosixPath | None) -> str:
    """A clip name a reader took from the file's own place (a BVH clip's file name, a release npz's folder),
    taken from the source's place instead: ``mobjaverse fetch`` stores files under their digest."""
    if local is None:
        return name
    here = PurePosixPath(str(local))
    if origin is None:
        # Blender names an object after a file name's stem with each byte that is not UTF-8 as "?": the name
        # is the stem's, escaped as a native reader's is, so both engines name the clip alike
        odd = "".join("?" if 0xDC80 <= ord(ch) <= 0xDCFF else ch for ch in here.stem)
        return printable(here.stem) if odd != here.stem and name == odd else name
    if name == here.stem:
        return printable(origin.stem)
    if name == here.parent.name and len(origin.parts) > 1:
        return printable(origin.parent.name)
    return name


def _with_source(
    result: ReadResult, source: str, info: dict | None = None, local: Path | str | None = None
) -> ReadResult:
    """Rows name ``source`` as their ``source_path``; a manifest's licence wins, its source goes to ``meta``, and
    names a reader took from the fetched file's place (``local``) come from the source's place."""
    import dataclasses

    licence = (info or {}).get("licence")
    origin = _source_place(info)

    def fix(prov):
        prov = dataclasses.replace(prov, source_path=source)
        return dataclasses.replace(prov, licence=licence) if licence else prov

    meta = None
    if info:
        extra = json.loads(info["metadata_json"]) if info.get("metadata_json") else None
        meta = {"source": {"url": info.get("source_url"), "name": info.get("source"), "metadata": extra}}
    clips = [
        c.replace(
            provenance=fix(c.provenance),
            clip_name=_source_clip_name(c.clip_name, local, origin),
            **({"meta_update": meta} if meta else {}),
        )
        for c in result.clips
    ]
    return ReadResult(
        [dataclasses.replace(a, provenance=fix(a.provenance)) for a in result.assets], clips, list(result.warnings)
    )


def _read_isolated(path: Path, options: IngestOptions) -> ReadResult | BaseException:
    try:
        return call_isolated(_read_one, path, options)
    except WorkerCrashed as e:
        reason = reason_for_exit(e.exitcode)
        if reason == "out_of_memory":
            return IngestError(
                reason,
                f"the reader grew its process by more than {options.native_memory_mb} MB and "
                "could not be interrupted; its process was ended",
                path,
            )
        if reason == "timeout":
            return IngestError(
                reason,
                f"the reader took longer than {options.native_timeout_s:g} s and could not be "
                "interrupted; its process was ended",
                path,
            )
        return IngestError("worker_crashed", f"the reader process died on this file (exit code {e.exitcode})", path)


def _with_input_roots(options: IngestOptions, paths: list, manifest) -> IngestOptions:
    """``options`` whose limits let links lead anywhere inside the inputs (and a manifest's folder), never out."""
    if options.limits.allowed_roots:
        return options
    roots = input_roots([*paths, *([] if manifest is None or "://" in str(manifest) else [manifest])])
    return dataclasses.replace(options, limits=dataclasses.replace(options.limits, allowed_roots=roots))


def plan_ingest(
    paths: Iterable[str | os.PathLike],
    out: str | os.PathLike,
    *,
    task_size: int = 32,
    options: IngestOptions | None = None,
    manifest: str | os.PathLike | None = None,
) -> dict:
    """What :func:`ingest` would do, writing nothing: files, tasks, and how many are already complete."""
    from .tasks.atomic import read_json
    from .tasks.plan import jsonable

    paths = list(paths)
    options = _with_input_roots(options or IngestOptions(), paths, manifest)
    target = storage.normalise(out, write=True)
    files, names, info = gather_inputs(paths, manifest, options.engine)
    tasks = make_tasks(files, task_size, options.engine, names, info)
    matches = None
    if isinstance(target, Path):
        _refuse_legacy(target)
        plan = layout.config_path(layout.ingest_stage_dir(target))
        if plan.is_file():
            matches = read_json(plan) == jsonable(plan_record(files, task_size, options, info, names))
        stage = IngestStage(target, options)
        done = sum(1 for t in tasks if matches and is_done(stage, t) is not None)
    else:
        done = None  # not checked remotely in a dry run
    existing = None if matches is None else "same" if matches else "other inputs or options"
    return {
        "out": str(out),
        "files": len(files),
        "tasks": len(tasks),
        "tasks_complete": done,
        "blender_files": sum(len(t.files) for t in tasks if t.blender),
        "formats": dict(sorted(Counter(PurePosixPath(str(f)).suffix.lower() for f in files).items())),
        "existing_plan": existing,
    }


def ingest(
    paths: Iterable[str | os.PathLike],
    out: str | os.PathLike,
    *,
    workers: int = 1,
    task_size: int = 32,
    options: IngestOptions | None = None,
    progress: bool = True,
    scheduler: str | None = None,
    executor: Executor | None = None,
    manifest: str | os.PathLike | None = None,
    append: bool = False,
) -> IngestSummary:
    """Ingest ``paths`` into the dataset folder ``out`` and return the summary.

    Rerunning with the same inputs resumes: tasks whose marker is trusted are skipped. Different inputs into
    the same folder are refused (the task plan would not match), unless the folder is emptied first.

    Args:
        workers: executor worker processes (each with its own Blender worker when Blender files are read);
            0 reads in this process (no crash isolation).
        scheduler: a dask scheduler address or ``local`` (a LocalCluster of ``workers``); None: a local pool.
        executor: an executor to use instead (it is not closed).
        manifest: a manifest (:mod:`mobjaverse.sources.manifest`) whose files are ingested too, each row's
            licence and source recorded on its clips.
        append: keep table files in ``out`` that this run's tasks did not write (they are read with the
            rest); by default such a folder is refused, since its rows would silently join the run's.
    """
    paths = list(paths)
    options = _with_input_roots(options or IngestOptions(), paths, manifest)
    target = storage.normalise(out, write=True)
    mirror = RemoteMirror(target) if isinstance(target, str) else None
    out = mirror.staging if mirror else target
    files, names, info = gather_inputs(paths, manifest, options.engine)
    duplicates = find_duplicates(files, names, options.limits.allowed_roots)
    tasks = make_tasks(files, task_size, options.engine, names, info, duplicates)
    _refuse_legacy(target if mirror is None else mirror)
    stage_dir = layout.ingest_stage_dir(out)
    layout.done_dir(stage_dir).mkdir(parents=True, exist_ok=True)
    if mirror:  # what is done is what the remote says is done
        for folder in (stage_dir, layout.done_dir(stage_dir)):
            mirror.pull(folder.relative_to(out).as_posix())
    for folder in (stage_dir, layout.done_dir(stage_dir)):
        remove_stale_tmp(folder)  # a plan or marker whose atomic write a kill cut short
    _check_plan(out, files, task_size, options, info, names)
    if not append:
        _refuse_foreign_tables(out, tasks)
    if mirror:
        mirror.push_file(layout.config_path(stage_dir))
    stage = IngestStage(out, options, remote=target if mirror else None)
    bar = tqdm(total=len(files), unit="file", desc="ingest", disable=not progress)

    def done(task: Task, marker: dict) -> None:
        if mirror:
            mirror.push_task(stage.marker(task), marker)
        bar.update(len(task.files))

    own = executor is None
    if own:
        inline = workers <= 0 and not scheduler
        executor = make_executor(scheduler, max(1, workers), inline=inline, start_method="fork")
    try:
        _, skipped = run_stage(stage, tasks, executor, on_done=done)
    finally:
        if own:
            executor.close()
        bar.close()
    summary = summarise(target)
    summary.tasks_skipped = skipped
    return summary


def _refuse_legacy(out: Path | RemoteMirror) -> None:
    """ValueError naming an ingest folder written with the earlier bookkeeping (``_tasks/plan.json`` and
    ``_tasks/task-NNNNN.done``), whose tasks this version does not resume."""
    if isinstance(out, RemoteMirror):
        where, legacy = out.url, out.remote.fs.isdir(f"{out.remote.path.rstrip('/')}/{layout.LEGACY_INGEST_TASKS_DIR}")
    else:
        where, legacy = str(out), (Path(out) / layout.LEGACY_INGEST_TASKS_DIR).is_dir()
    if legacy:
        raise ValueError(
            f"{where} is an ingest folder of an earlier version (its plan and task markers are in "
            f"{layout.LEGACY_INGEST_TASKS_DIR}/; this version keeps them in "
            f"{layout.INGEST_STAGE_DIR}/): its tasks cannot be resumed; ingest into an empty folder"
        )


def _refuse_foreign_tables(out: Path, tasks: list[Task]) -> None:
    """ValueError naming the table files in ``out`` that no task of this plan wrote or is about to redo."""
    vouched: set[str] = set()
    for m in layout.done_dir(layout.ingest_stage_dir(out)).glob("*.json"):
        try:
            vouched |= {o["path"] for o in json.loads(m.read_text()).get("outputs", [])}
        except (OSError, ValueError, AttributeError, KeyError, TypeError):
            continue  # a torn marker: its task is redone from a clean slate
    prefixes = tuple(f"{layout.task_name(t.index)}-" for t in tasks)
    foreign = []
    for table in TABLES:
        folder = layout.table_dir(out, table)
        for f in sorted(folder.glob("*.parquet")) if folder.is_dir() else []:
            rel = f.relative_to(out).as_posix()
            if rel not in vouched and not f.name.startswith(prefixes):
                foreign.append(rel)
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise ValueError(
            f"{out} holds tables this ingest did not write ({shown}): their rows would join this "
            "run's; use an empty folder, or pass --append to keep them"
        )


def _check_plan(
    out: Path, files: list, task_size: int, options: IngestOptions, info: dict | None = None, names: dict | None = None
) -> None:
    current = plan_record(files, task_size, options, info, names)
    try:
        check_plan(layout.config_path(layout.ingest_stage_dir(out)), current, str(out))
    except PlanMismatch as e:
        raise ValueError(str(e)) from None


def summarise(out: str | os.PathLike) -> IngestSummary:
    """Totals over the finished shards in ``out`` (a folder or URL; reads a few columns, never the motion arrays)."""
    out = storage.normalise(out)
    s = IngestSummary()
    plan = storage.join(out, layout.INGEST_STAGE_DIR, layout.CONFIG_FILE)
    if isinstance(plan, Path):
        if plan.is_file():
            s.files = len(json.loads(plan.read_text())["files"])
    else:
        r = storage.Remote.of(plan)
        if r.fs.exists(r.path):
            s.files = len(json.loads(r.fs.cat_file(r.path))["files"])
    c = read_columns(out, "clips", ["num_joints", "num_frames", "topology_hash", "source_format"]).to_pydict()
    nj = c["num_joints"]
    s.clips = len(nj)
    s.frames = int(sum(c["num_frames"]))
    s.unique_topologies = len(set(c["topology_hash"]))
    s.joints_min, s.joints_max = (min(nj), max(nj)) if nj else (0, 0)
    s.formats = Counter(c["source_format"])
    s.assets = read_columns(out, "assets", ["asset_id"]).num_rows
    s.failures = Counter(read_columns(out, "failures", ["reason"]).column("reason").to_pylist())
    return s


def iter_failures(out: str | os.PathLike) -> Iterator[dict]:
    """The failure rows of an ingest folder."""
    if shard_files(out, "failures"):
        yield from ShardReader(out, "failures")

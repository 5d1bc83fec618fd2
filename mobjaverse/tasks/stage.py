"""The stage contract shared by ingest and every curation stage, and the one function executors run.

A :class:`TaskStage` says which tables a task writes and where (:meth:`TaskStage.outputs`), and does the
work of one task into a :class:`TaskSink` (:meth:`TaskStage.execute`), optionally in isolated mode (each
item in a process of its own). :func:`run_task` does the rest, the same for every stage: skip a task
whose marker is trusted, clean what an unfinished attempt left, run, commit the shards durably, and only
then write the marker that lists them with their sizes and checksums.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .atomic import boot_id
from .markers import check_marker, clean_task_outputs, write_marker


@dataclass(frozen=True)
class Output:
    """Where a task writes one table: ``folder/<prefix>-NNNNN.parquet``."""

    table: str
    folder: Path
    prefix: str


class TaskStage:
    """Base of a stage that the task framework runs (picklable: it travels to the workers with each task).

    Subclasses set :attr:`name` and implement :meth:`outputs`, :meth:`marker` and :meth:`execute`.
    """

    name: str = "stage"
    #: ``size`` or ``checksum``: how much :func:`run_task` re-reads to trust a marker on resume
    verify: str = "checksum"
    #: tables written without ``fsync`` (``ShardWriter(durable=False)``): for outputs that can be made again
    #: from an input that is kept. The marker records the boot they were written in (``"unsynced"``), so that
    #: after a machine crash they are checked (:func:`~mobjaverse.tasks.markers.unsynced_damage`)
    unsynced_tables: tuple[str, ...] = ()

    def root(self) -> Path:
        """The folder marker paths are relative to (the run's output folder)."""
        raise NotImplementedError

    def outputs(self, task: Any) -> list[Output]:
        raise NotImplementedError

    def marker(self, task: Any) -> Path:
        raise NotImplementedError

    def task_id(self, task: Any) -> dict[str, Any]:
        """What identifies the task in its marker (a marker of another task is not trusted)."""
        raise NotImplementedError

    def writer_options(self, table: str) -> dict[str, Any]:
        return {}

    def check(self, task: Any) -> dict[str, Any] | None:
        """The trusted marker of ``task`` or None; override where outputs live elsewhere (object storage)."""
        return check_marker(self.marker(task), self.task_id(task), self.root(), self.verify)

    def execute(self, task: Any, sink: TaskSink, isolate: bool) -> dict[str, Any]:
        """Do the work of ``task`` into ``sink``; return JSON-able facts for the marker (counts ...)."""
        raise NotImplementedError

    def warm_up(self) -> None:
        """Load (or compile) once per process what every task needs, before the task's time starts: a compiled
        kernel's first call is not the work of the stage that happens to make it (see :func:`run_task`)."""


class TaskSink:
    """The shard writers of one task, opened lazily; committed together before the marker is written."""

    def __init__(self, stage: TaskStage, task: Any):
        from mobjaverse.shards import ShardWriter

        self._make = ShardWriter
        self.stage = stage
        self.outputs = {o.table: o for o in stage.outputs(task)}
        self.writers: dict[str, Any] = {}

    def writer(self, table: str):
        w = self.writers.get(table)
        if w is None:
            o = self.outputs[table]
            options = dict(self.stage.writer_options(table))
            if table in self.stage.unsynced_tables:
                options["durable"] = False
            w = self.writers[table] = self._make(o.folder.parent, o.folder.name, prefix=o.prefix, **options)
        return w

    def write(self, table: str, row: dict[str, Any]) -> None:
        self.writer(table).write(row)

    def write_many(self, table: str, rows) -> None:
        self.writer(table).write_many(rows)

    def commit(self) -> list[Path]:
        files: list[Path] = []
        for table in self.outputs:  # a fixed order: the marker lists files the same way every time
            if table in self.writers:
                files += self.writers[table].close()
        return files

    def abort(self) -> None:
        for w in self.writers.values():
            w.abort()


@dataclass(frozen=True)
class TaskSpec:
    """One task of one stage, as sent to a worker."""

    stage: TaskStage
    task: Any
    isolate: bool = False

    @property
    def key(self) -> str:
        return f"{self.stage.name}:{self.stage.marker(self.task).name}"


def is_done(stage: TaskStage, task: Any) -> dict[str, Any] | None:
    """The trusted marker of ``task``, or None (missing, torn, of another task, or outputs damaged)."""
    return stage.check(task)


def clean(stage: TaskStage, task: Any) -> None:
    """Remove every output and the untrusted marker of an unfinished ``task``."""
    for o in stage.outputs(task):
        clean_task_outputs([o.folder], o.prefix)
    clean_task_outputs([], "", stage.marker(task))


def run_task(spec: TaskSpec) -> dict[str, Any]:
    """Run one task and write its marker; returns the marker's content. Idempotent."""
    stage, task = spec.stage, spec.task
    done = is_done(stage, task)
    if done is not None:
        return done
    clean(stage, task)
    w0 = time.perf_counter()
    stage.warm_up()
    t0 = time.perf_counter()
    sink = TaskSink(stage, task)
    try:
        info = stage.execute(task, sink, spec.isolate)
        files = sink.commit()
    except BaseException:
        sink.abort()
        raise
    info = {**info, "seconds": round(time.perf_counter() - t0, 4)}
    if t0 - w0 >= 0.001:  # this process loaded or compiled its kernels first: reported apart from the task's time
        info["warm_up_seconds"] = round(t0 - w0, 4)
    unsynced = [t for t in stage.unsynced_tables if t in sink.writers]
    if unsynced:
        info["unsynced"] = {"tables": unsynced, "boot": boot_id()}
    return write_marker(stage.marker(task), stage.task_id(task), stage.root(), files, info)


def run_isolated(spec: TaskSpec) -> dict[str, Any]:
    """:func:`run_task` with every item of the task in a process of its own (after repeated worker deaths)."""
    return run_task(replace(spec, isolate=True))


def run_stage(stage: TaskStage, tasks: list[Any], executor, on_done=None) -> tuple[list[dict[str, Any]], int]:
    """Run every task of ``stage`` not already done; returns (the markers of all tasks in order, tasks skipped).

    Trusted markers are kept; every other task is cleaned and run on ``executor`` with crash recovery
    (:func:`~mobjaverse.tasks.executors.run_tasks`). ``on_done(task, marker)`` is called as tasks finish.
    """
    from .executors import run_tasks

    markers: dict[int, dict[str, Any]] = {}
    todo = []
    for i, t in enumerate(tasks):
        m = is_done(stage, t)
        if m is None:
            clean(stage, t)
            todo.append((i, t))
        else:
            markers[i] = m
    position = {id(t): i for i, t in todo}
    specs = [TaskSpec(stage, t) for _, t in todo]

    def finished(spec: TaskSpec, marker: dict[str, Any]) -> None:
        markers[position[id(spec.task)]] = marker
        if on_done is not None:
            on_done(spec.task, marker)

    run_tasks(executor, run_task, specs, run_isolated, key=lambda s: s.key, on_result=finished)
    return [markers[i] for i in range(len(tasks))], len(tasks) - len(todo)

"""Deterministic tasks, their outputs and completion markers: what makes a run resumable.

A stage's input (a folder of clip shards) is split into tasks by walking the shards in name order and
grouping consecutive row groups of one file until a task holds at least ``rows_per_task`` rows. The split
depends only on the input files, so a rerun, or another executor, makes the same tasks. Task ``k``
writes ``clips/task-<k>-<n>.parquet`` and ``decisions/task-<k>-<n>.parquet`` in the stage folder, then
its marker ``_done/task-<k>.json`` (written to a temporary name and renamed, so it exists only
complete). A rerun skips tasks with a marker and first deletes whatever an unfinished task left behind.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from mobjaverse.shards import ShardWriter, shard_files

from .base import TaskContext

log = logging.getLogger(__name__)

DONE_DIR = "_done"
PLAN_FILE = "_plan.json"
STAGE_FILE = "_stage.json"


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to ``path`` so that it appears whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True, default=str)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


@dataclass(frozen=True)
class Task:
    """One unit of work: a run of row groups of one input shard.

    Attributes:
        index: position in the stage's task list (names the outputs).
        file: the input shard.
        groups: ``(first, stop)`` row-group range in that file.
        rows: number of input rows.
    """

    index: int
    file: str
    groups: tuple[int, int]
    rows: int

    @property
    def name(self) -> str:
        return f"task-{self.index:05d}"


def make_tasks(input_dir: Path, rows_per_task: int) -> list[Task]:
    """Split the clip shards under ``input_dir`` into tasks (deterministic for the same files)."""
    if rows_per_task < 1:
        raise ValueError(f"rows_per_task must be >= 1, got {rows_per_task}")
    tasks: list[Task] = []
    for f in shard_files(input_dir, "clips"):
        md = pq.ParquetFile(f).metadata
        start, rows = 0, 0
        for g in range(md.num_row_groups):
            rows += md.row_group(g).num_rows
            if rows >= rows_per_task:
                tasks.append(Task(len(tasks), str(f), (start, g + 1), rows))
                start, rows = g + 1, 0
        if start < md.num_row_groups:
            tasks.append(Task(len(tasks), str(f), (start, md.num_row_groups), rows))
    return tasks


def marker_path(stage_dir: Path, task: Task) -> Path:
    return stage_dir / DONE_DIR / f"{task.name}.json"


def clean_partial(stage_dir: Path, task: Task) -> None:
    """Remove every output of an unfinished attempt of ``task`` (finished shards and temporary files)."""
    for table in ("clips", "decisions"):
        d = stage_dir / table
        if not d.is_dir():
            continue
        for p in list(d.glob(f"{task.name}-*.parquet")) + list(d.glob(f".{task.name}-*.tmp")):
            p.unlink(missing_ok=True)
    # a marker whose atomic write was cut short (killed between writing and renaming it)
    for p in (stage_dir / DONE_DIR).glob(f".{task.name}.json.tmp*"):
        p.unlink(missing_ok=True)


@dataclass
class TaskSpec:
    """Everything a worker needs to run one task; small and picklable (sent to dask workers as is)."""

    stage_key: str
    params: dict[str, Any]
    task: Task
    context: TaskContext
    writer: dict[str, Any] = field(default_factory=dict)


def stage_class(key: str):
    from .stages import REGISTRY

    try:
        spec = REGISTRY[key]
    except KeyError:
        raise ValueError(f"unknown stage {key!r}; known: {sorted(REGISTRY)}") from None
    mod, cls = spec.split(":")
    return getattr(importlib.import_module(mod), cls)


def read_task_rows(task: Task):
    """Yield the raw rows of a task one row group at a time (binary columns as bytes)."""
    pf = pq.ParquetFile(task.file, memory_map=True)
    for g in range(*task.groups):
        yield pf.read_row_group(g, use_threads=False).to_pylist()


def run_task(spec: TaskSpec) -> dict[str, Any]:
    """Run one task of one stage and write its marker; returns the marker's content.

    This is the only function executors call. It is idempotent: a task whose marker exists is not run
    again, and a task without one starts from a clean slate.
    """
    sd = spec.context.stage_dir
    marker = marker_path(sd, spec.task)
    if marker.exists():
        return read_json(marker)
    clean_partial(sd, spec.task)
    t0 = time.perf_counter()
    stage = stage_class(spec.stage_key).from_config(spec.params)
    stage.setup(spec.context)
    clips = ShardWriter(sd, "clips", prefix=spec.task.name, **spec.writer)
    decisions = ShardWriter(sd, "decisions", prefix=spec.task.name)
    try:
        for batch in read_task_rows(spec.task):
            clips.write_many(stage.process_batch(batch))
            decisions.write_many(stage.take_decisions())
        files = [p.name for p in clips.close()] + [p.name for p in decisions.close()]
    except BaseException:
        clips.abort()
        decisions.abort()
        raise
    out = {
        "task": spec.task.name,
        "input": os.path.basename(spec.task.file),
        "groups": list(spec.task.groups),
        "rows_in": stage.counts.get("in", 0),
        "rows_out": stage.counts.get("kept", 0),
        "counts": dict(sorted(stage.counts.items())),
        "files": files,
        "seconds": round(time.perf_counter() - t0, 4),
    }
    write_json_atomic(marker, out)
    return out


@lru_cache(maxsize=4)
def _cached_plan(path: str, mtime: float) -> dict[str, Any]:
    return read_json(Path(path))


def load_plan(stage_dir: Path) -> dict[str, Any]:
    """The plan of a dataset-level stage (cached per process: many tasks share one worker)."""
    p = Path(stage_dir) / PLAN_FILE
    if not p.exists():
        raise FileNotFoundError(f"{p} is missing: the plan of a dataset stage is made before its tasks run")
    return _cached_plan(str(p), p.stat().st_mtime)

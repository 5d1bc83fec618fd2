"""Curation stages as stages of the task framework (:mod:`mobjaverse.tasks`), the same one ingest runs on.

A stage's input (a folder of clip shards) is split into tasks by walking the shards in name order and
grouping consecutive row groups of one file until a task holds at least ``rows_per_task`` rows. The split
depends only on the input files, so a rerun, or another executor, makes the same tasks. Task ``k`` of stage
``NN_name`` writes ``NN_name/clips/task-<k>-<n>.parquet`` and ``decisions/NN_name-task-<k>-<n>.parquet`` (the
run's one decisions table), then its marker ``NN_name/_done/task-<k>.json``, which lists those files with
their sizes and checksums; a rerun trusts a marker only when they are intact, and first deletes whatever an
unfinished task left behind. Everything below (plan, markers, atomic writes, executors, crash isolation) is
the library's; this module only says what a curation task reads and writes.

Consecutive per-clip stages run **fused** (:class:`SegmentStage`): one task reads the first stage's input,
hands each clip from stage to stage in memory and writes the last stage's clips once, with every stage's
decisions under that stage's name. The storage (reading, encoding, checksums, fsync) is paid once for the
segment instead of once per stage, and the results are the same rows (:func:`as_stored`).
"""

from __future__ import annotations

import importlib
import logging
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobjaverse.arrow_rows import ArrowRow, table_rows
from mobjaverse.shards import named, open_shard, shard_files
from mobjaverse.tasks import Output, TaskSink, TaskStage, WorkerCrashed, call_isolated
from mobjaverse.tasks.atomic import read_json, write_json_atomic  # noqa: F401 (re-exported)
from mobjaverse_schemas import layout
from mobjaverse_schemas.layout import DONE_DIR, STAGE_FILE, WARNINGS_FILE  # noqa: F401 (re-exported)

from .base import Decision, TaskContext, as_stored
from .plans import PLAN_FILE, load_plan  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)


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
        return layout.task_name(self.index)


def make_tasks(input_dir: Path, rows_per_task: int) -> list[Task]:
    """Split the clip shards under ``input_dir`` into tasks (deterministic for the same files)."""
    if rows_per_task < 1:
        raise ValueError(f"rows_per_task must be >= 1, got {rows_per_task}")
    tasks: list[Task] = []
    for f in shard_files(input_dir, "clips"):
        md = open_shard(f).metadata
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
    return layout.marker_path(stage_dir, task.name)


def stage_spec(key: str) -> str:
    """The ``module:class`` of a registered stage."""
    from .stages import REGISTRY

    try:
        return REGISTRY[key]
    except KeyError:
        raise ValueError(f"unknown stage {key!r}; known: {sorted(REGISTRY)}") from None


def stage_class(key: str, spec: str | None = None):
    mod, cls = (spec or stage_spec(key)).split(":")
    return getattr(importlib.import_module(mod), cls)


def read_task_rows(task: Task):
    """Yield the raw rows of a task one row group at a time (binary columns as zero-copy numpy views, each row
    able to pass itself through unchanged: :func:`mobjaverse.arrow_rows.table_rows`)."""
    pf = open_shard(task.file)
    for g in range(*task.groups):
        with named(task.file):
            table = pf.read_row_group(g, use_threads=False)
        yield table_rows(table)


@dataclass
class CurationStage(TaskStage):
    """One configured curation stage over one run, as the task framework sees it (picklable)."""

    key: str
    params: dict[str, Any]
    context: TaskContext
    writer: dict[str, Any] | None = None
    #: ``module:class``, resolved in the driver (so workers need no registry of their own)
    impl: str | None = None

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.key

    def root(self) -> Path:
        return self.context.run_dir

    def outputs(self, task: Task) -> list[Output]:
        sd = self.context.stage_dir
        return [
            Output(layout.CLIPS, layout.clips_dir(sd), task.name),
            Output(
                layout.DECISIONS, layout.table_dir(self.context.run_dir, layout.DECISIONS), f"{sd.name}-{task.name}"
            ),
        ]

    def marker(self, task: Task) -> Path:
        return marker_path(self.context.stage_dir, task)

    def task_id(self, task: Task) -> dict[str, Any]:
        return {"stage": self.key, "input": Path(task.file).name, "groups": list(task.groups), "rows": task.rows}

    def writer_options(self, table: str) -> dict[str, Any]:
        return dict(self.writer or {}) if table == "clips" else {}

    def build(self):
        stage = stage_class(self.key, self.impl).from_config(self.params)
        stage.setup(self.context)
        return stage

    def warm_up(self) -> None:
        warm_kernels()

    def execute(self, task: Task, sink: TaskSink, isolate: bool) -> dict[str, Any]:
        if isolate:
            counts = self._execute_isolated(task, sink)
        else:
            stage = self.build()
            for batch in read_task_rows(task):
                sink.write_many("clips", stage.process_batch(batch))
                sink.write_many("decisions", stage.take_decisions())
            counts = stage.counts
        return {
            "task": task.name,
            "input": Path(task.file).name,
            "groups": list(task.groups),
            "rows_in": counts.get("in", 0),
            "rows_out": counts.get("kept", 0),
            "counts": dict(sorted(counts.items())),
        }

    def _execute_isolated(self, task: Task, sink: TaskSink) -> Counter:
        counts: Counter = Counter()
        for batch in read_task_rows(task):
            for row in batch:
                out = self.isolated_row(row, counts, sink)
                if out is not None:
                    sink.write("clips", out)
        return counts

    def isolated_row(self, row, counts: Counter, sink: TaskSink, decisions: str = "decisions"):
        """``row`` through this stage in a process of its own: the row out, or None when the stage dropped it
        or it ended the process (a ``worker_crashed`` decision); its decisions go to ``sink``'s ``decisions``."""
        try:
            out, rows, delta = call_isolated(_process_one, self, row)
        except WorkerCrashed as e:
            counts.update({"in": 1, "dropped:worker_crashed": 1})
            d = Decision(str(row.get("clip_id")), False, False, "worker_crashed", str(e))
            sink.write(decisions, d.to_row(self.key))
            return None
        counts.update(delta)
        sink.write_many(decisions, rows)
        return out


def warm_kernels() -> None:
    """Load the compiled forward kinematics in this process (from numba's on-disk cache; compiled on a process's
    first use when no cache holds it), so that no stage's figures carry it."""
    from mobjaverse import kinematics_jit

    kinematics_jit.kernel()


def can_lead(cls) -> bool:
    """Whether stages may run fused after one of class ``cls`` (its clips handed on in memory). A stage that keeps
    its input or reads outside state (manual_review) may head a segment (the segment's input is what it keeps, and
    a change of that state redoes the segment), never follow in one."""
    return bool(
        getattr(cls, "streams", True) and getattr(cls, "fusable", True) and not getattr(cls, "writes_assets", False)
    )


def can_follow(cls, before: list | tuple = ()) -> bool:
    """Whether a stage of class ``cls`` may run fused after the stages of classes ``before`` (the segment so far,
    the last of which :func:`can_lead`). A per-clip stage may. A dataset stage plans over its whole input, so it
    may only when that input is known before the segment runs: every stage before it is a dataset stage whose
    plan names the clips it drops (:meth:`~mobjaverse_pipelines.base.DatasetStage.planned_drops`) and whose
    ``apply`` changes none of the columns this one's plan reads (``plan_columns``, declared)."""
    from .base import DatasetStage

    if not can_lead(cls) or getattr(cls, "keeps_input", False) or getattr(cls, "refresh_on_change", False):
        return False
    if not issubclass(cls, DatasetStage):
        return True
    reads = cls.plan_columns
    return (
        reads is not None
        and bool(before)
        and all(
            issubclass(b, DatasetStage)
            and b.planned_drops is not DatasetStage.planned_drops
            and b.changes_columns is not None
            and not set(b.changes_columns) & set(reads)
            for b in before
        )
    )


def _timed(rows, seconds: dict[str, float], key: str):
    """``rows`` as they are, adding the time spent producing each to ``seconds[key]``."""
    it = iter(rows)
    while True:
        t = time.perf_counter()
        try:
            row = next(it)
        except StopIteration:
            seconds[key] += time.perf_counter() - t
            return
        seconds[key] += time.perf_counter() - t
        yield row


def as_row(row):
    """A row for the next stage: an :class:`~mobjaverse.arrow_rows.ArrowRow` passed on unchanged becomes the row
    dict it stands for (:func:`as_stored` otherwise)."""
    if isinstance(row, ArrowRow):
        return table_rows(row.table.slice(row.index, 1))[0]
    return as_stored(row)


@dataclass
class SegmentStage(TaskStage):
    """Consecutive curation stages fused into one task (picklable). Task ``k`` reads the first member's input,
    writes ``<last>/clips/task-k-*`` and ``decisions/<member>-task-k-*`` for every member, and its marker
    ``<last>/_done/task-k.json`` lists them all, with each member's counts."""

    members: list[CurationStage]

    @property
    def name(self) -> str:  # type: ignore[override]
        return "+".join(m.key for m in self.members)

    def root(self) -> Path:
        return self.members[-1].root()

    def outputs(self, task: Task) -> list[Output]:
        last = self.members[-1]
        outs = [Output(layout.CLIPS, layout.clips_dir(last.context.stage_dir), task.name)]
        for m in self.members:
            outs.append(
                Output(
                    f"decisions:{m.key}",
                    layout.table_dir(m.context.run_dir, layout.DECISIONS),
                    f"{m.context.stage_dir.name}-{task.name}",
                )
            )
        return outs

    def marker(self, task: Task) -> Path:
        return self.members[-1].marker(task)

    def warm_up(self) -> None:
        warm_kernels()

    def task_id(self, task: Task) -> dict[str, Any]:
        return {
            "stages": [m.key for m in self.members],
            "input": Path(task.file).name,
            "groups": list(task.groups),
            "rows": task.rows,
        }

    def writer_options(self, table: str) -> dict[str, Any]:
        return self.members[-1].writer_options(table)

    def execute(self, task: Task, sink: TaskSink, isolate: bool) -> dict[str, Any]:
        own: dict[str, float] = {}  # each stage's own seconds (not split in isolated mode)
        if isolate:
            counts = self._execute_isolated(task, sink)
        else:
            stages = [m.build() for m in self.members]
            inclusive = dict.fromkeys((m.key for m in self.members), 0.0)  # a stage's pulls include its upstream's
            for batch in read_task_rows(task):
                table = batch[0].source.table if batch else None

                def handoff(row, _batch=batch, _table=table):
                    # a row a stage passed on unchanged is its input's Arrow row: the next stage reads the row
                    # dict it came from (the same values, and it can still be passed through to the writer)
                    if isinstance(row, ArrowRow):
                        return _batch[row.index] if row.table is _table else as_row(row)
                    return as_stored(row)

                rows = batch
                for m, st in zip(self.members, stages, strict=True):
                    rows = _timed(st.process_batch(map(handoff, rows)), inclusive, m.key)
                sink.write_many("clips", rows)  # pulls every row through the chain
                for m, st in zip(self.members, stages, strict=True):
                    sink.write_many(f"decisions:{m.key}", st.take_decisions())
            counts = {m.key: st.counts for m, st in zip(self.members, stages, strict=True)}
            keys = [m.key for m in self.members]
            own = {k: round(inclusive[k] - (inclusive[keys[i - 1]] if i else 0.0), 4) for i, k in enumerate(keys)}
        first, last = counts[self.members[0].key], counts[self.members[-1].key]
        return {
            "task": task.name,
            "input": Path(task.file).name,
            "groups": list(task.groups),
            "rows_in": first.get("in", 0),
            "rows_out": last.get("kept", 0),
            "members": {k: dict(sorted(c.items())) for k, c in counts.items()},
            "member_seconds": own,
        }

    def _execute_isolated(self, task: Task, sink: TaskSink) -> dict[str, Counter]:
        """Every clip through every member in a process of its own, so a crash is charged to the clip and the
        stage it happened in."""
        counts: dict[str, Counter] = {m.key: Counter() for m in self.members}
        for batch in read_task_rows(task):
            for row in batch:
                for m in self.members:
                    row = m.isolated_row(as_row(row), counts[m.key], sink, f"decisions:{m.key}")
                    if row is None:
                        break
                if row is not None:
                    sink.write("clips", row)
        return counts


def _process_one(stage_def: CurationStage, row: dict[str, Any]):
    """One row through a fresh stage, in a process of its own: (row out or None, decision rows, counts)."""
    stage = stage_def.build()
    out = list(stage.process_batch([row]))
    return (out[0] if out else None), stage.take_decisions(), dict(stage.counts)

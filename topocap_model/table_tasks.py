"""Tables made from a dataset folder's own tables (``videos`` from ``clips``, ``features`` from ``videos``), written
on the task framework (:mod:`mobjaverse.tasks`) as ingest and every curation stage are.

A table ``T`` of the folder ``DATA`` keeps its bookkeeping with it, in the task framework's one dialect (the table's
folder is its stage folder; names from :mod:`mobjaverse_schemas.layout`):

``DATA/T/_config.json``
    what the table is made of: every option that changes its rows, and its input's identity (each input shard's
    name, size and checksum, so that a curation rerun or a new render that changes the input changes the plan).
``DATA/T/_done/task-NNNNN.json``
    the completion marker of task ``k``, written after its shards ``DATA/T/task-k-NNNNN.parquet`` are committed,
    listing them with their sizes and checksums (paths relative to ``DATA``, as ``mobjaverse verify`` reads them).

A rerun with the same plan skips the tasks whose marker is trusted and redoes the others from a clean slate, so a
killed run resumes. A rerun with another plan, or into a table this command did not write, is refused with the
folder and what differs, as ``mobjaverse curate`` refuses a stage folder made otherwise: stale rows are never
kept beside new ones. ``overwrite`` builds the new table in ``DATA/.T.new/T/`` (resumable like any other) and
puts it in place of the old one only once every task is done, so readers see the old table or the new one,
whole. Readers check the rest (:func:`unfinished`: a table a killed run left part-written; :func:`made_from_other`:
a table made from another version of its input).
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobjaverse.tasks import InlineExecutor, Output, PlanMismatch, TaskStage, check_plan, read_json
from mobjaverse.tasks.atomic import fsync_dir, remove_stale_tmp
from mobjaverse.tasks.markers import digest_file
from mobjaverse.tasks.plan import jsonable
from mobjaverse.tasks.stage import run_stage
from mobjaverse_schemas import layout

log = logging.getLogger(__name__)

#: files of an encoder's weights folder hashed into a plan, at most
MAX_IDENTITY_FILES = 10_000
_TASK_SHARD = re.compile(r"task-(\d{5})-\d{5}\.parquet")


def shard_identity(data: str | os.PathLike, table: str) -> list[list]:
    """``[[name, size, checksum], ...]`` of the shards of ``data/table`` (empty when there is no such table)."""
    from mobjaverse.shards import shard_files

    if not layout.table_dir(data, table).is_dir():
        return []
    return [[f.name, f.stat().st_size, digest_file(f)] for f in shard_files(data, table)]


def folder_identity(path: str | os.PathLike) -> list[list]:
    """``[[relative path, size, checksum], ...]`` of every file under ``path`` (an encoder's weights folder).

    Raises:
        ValueError: more than :data:`MAX_IDENTITY_FILES` files.
    """
    root = Path(path)
    files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    if len(files) > MAX_IDENTITY_FILES:
        raise ValueError(f"{root}: {len(files)} files, more than the {MAX_IDENTITY_FILES} a weights folder may hold")
    return [[p.relative_to(root).as_posix() if p != root else p.name, p.stat().st_size, digest_file(p)] for p in files]


@dataclass(frozen=True)
class TableTask:
    """Task ``index`` of a table: the input rows ``rows`` (positions), whose ids ``ids`` name it in its marker."""

    index: int
    rows: tuple[int, ...]
    ids: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"task-{self.index:05d}"


def make_tasks(positions: list[int], ids: list[str], per_task: int) -> list[TableTask]:
    """``positions`` (with their ``ids``) in consecutive tasks of ``per_task``."""
    if per_task < 1:
        raise ValueError(f"rows per task must be >= 1, got {per_task}")
    return [
        TableTask(k // per_task, tuple(positions[k : k + per_task]), tuple(ids[k : k + per_task]))
        for k in range(0, len(positions), per_task)
    ]


class TableStage(TaskStage):
    """A stage writing one table of a dataset folder, task by task; subclasses set :attr:`table` and
    :meth:`execute`. ``out`` is where the table's folder is made: the dataset folder, or the staging folder of an
    overwrite (the markers' paths, relative to it, are then right once the table is moved into place)."""

    table: str = "table"
    out: Path

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.table

    def root(self) -> Path:
        return self.out

    def outputs(self, task: TableTask) -> list[Output]:
        return [Output(self.table, layout.table_dir(self.out, self.table), task.name)]

    def marker(self, task: TableTask) -> Path:
        return layout.marker_path(layout.table_dir(self.out, self.table), task.name)

    def task_id(self, task: TableTask) -> dict[str, Any]:
        return {"table": self.table, "index": task.index, "ids": list(task.ids)}


def differences(old: Any, new: Any, name: str = "") -> list[str]:
    """What differs between two plans, one line per option (an input that changed: ``input.clips changed``)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            if old.get(k) != new.get(k):
                out += differences(old.get(k), new.get(k), f"{name}.{k}" if name else str(k))
        return out
    shown = [json.dumps(v) for v in (old, new)]
    if max(len(s) for s in shown) > 60:
        return [f"{name} changed"]
    return [f"{name} {shown[0]} -> {shown[1]}"]


def _foreign(folder: Path, tasks: int) -> list[str]:
    """Shards of ``folder`` that no task of a plan of ``tasks`` tasks writes."""
    out = []
    for f in sorted(folder.glob("*.parquet")) if folder.is_dir() else []:
        m = _TASK_SHARD.fullmatch(f.name)
        if not f.name.startswith(".") and (m is None or int(m.group(1)) >= tasks):
            out.append(f.name)
    return out


def unfinished(data: str | os.PathLike, table: str) -> str | None:
    """Why ``data/table`` is not whole (tasks of its plan lack their marker: a run was interrupted), or None: whole,
    or not made by a task stage (no plan), or on object storage."""
    from mobjaverse import storage

    if storage.is_remote(data):
        return None
    folder = layout.table_dir(data, table)
    try:
        plan = read_json(layout.config_path(folder))
        total = int(plan["tasks"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    done = len(list(layout.done_dir(folder).glob("task-*.json")))
    if done >= total:
        return None
    return f"{folder}: {done} of its {total} tasks are done; run `{plan.get('command')}` again to finish it"


def made_from_other(data: str | os.PathLike, table: str, source: str) -> str | None:
    """Why ``data/table`` was made from another ``data/source`` table than the one there now (its plan's input
    lists other shard names or sizes: the source was made again since), or None. Sizes, not checksums: cheap enough
    for every reader, and a table made again from other options or inputs differs in them."""
    from mobjaverse import storage
    from mobjaverse.shards import shard_files

    if storage.is_remote(data):
        return None
    folder, source_dir = layout.table_dir(data, table), layout.table_dir(data, source)
    try:
        recorded = read_json(layout.config_path(folder))["input"][source]
        then = [[str(name), int(size)] for name, size, *_ in recorded]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    now = [[f.name, f.stat().st_size] for f in shard_files(data, source)] if source_dir.is_dir() else []
    if now == then:
        return None
    return f"{folder} was made from another {source} table than {source_dir}; make it again"


def _recover(data: Path, table: str) -> None:
    """Finish a swap a kill interrupted (the old table moved away, the new one not yet in place) and remove what an
    earlier swap left."""
    final, staged = layout.table_dir(data, table), layout.table_dir(data / f".{table}.new", table)
    if not final.exists() and layout.config_path(staged).is_file():
        os.replace(staged, final)
        fsync_dir(data)
    shutil.rmtree(data / f".{table}.old", ignore_errors=True)


def build_table(
    data: str | os.PathLike,
    table: str,
    plan: dict[str, Any],
    tasks: list[TableTask],
    make_stage: Callable[[Path], TableStage],
    command: str,
    overwrite: bool = False,
    executor=None,
    on_done: Callable[[TableTask, dict], None] | None = None,
) -> tuple[list[dict[str, Any]], int]:
    """Write ``data/table`` from ``tasks`` under ``plan``; see the module docstring.

    Args:
        make_stage: the stage writing into a given folder (the dataset folder, or the staging one).
        command: the command that writes the table, named in messages.
        overwrite: replace a table of another plan (once the new one is complete) instead of refusing it.
        executor: where tasks run (default: in this process).
        on_done: called with each task run now and its marker.

    Returns:
        The markers of every task in order, and how many tasks were already done.

    Raises:
        PlanMismatch: the table was made with another plan, or not by this command, and ``overwrite`` is off.
    """
    data = Path(data)
    final, staging = layout.table_dir(data, table), data / f".{table}.new"
    plan = {**plan, "tasks": len(tasks)}  # (given by the plan's options: recorded for readers, see unfinished)
    _recover(data, table)
    saved_file = layout.config_path(final)
    try:
        saved = read_json(saved_file) if saved_file.is_file() else None
    except ValueError:
        saved = None  # unreadable (written by hand?): the table counts as one of unknown making
    wanted = jsonable(plan)
    # without a plan nothing in the folder is known to be this command's: every shard is foreign
    foreign = _foreign(final, 0 if saved is None else len(tasks))
    if saved == wanted and not foreign:
        out = data
        if staging.exists():
            log.info(
                "%s: removing the unfinished replacement %s (this run matches the table in place)", final, staging
            )
            shutil.rmtree(staging)
    elif saved is None and not foreign:
        out = data  # a new table; markers of no plan (a kill before any shard) vouch for nothing
        shutil.rmtree(layout.done_dir(final), ignore_errors=True)
    elif not overwrite:
        if saved is None:
            why = (
                f"holds shards {command} did not write ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''})"
            )
        elif saved != wanted:
            why = "was made with other options or another input: " + "; ".join(differences(saved, wanted))
        else:
            why = f"holds shards no task of its plan writes ({', '.join(foreign[:3])})"
        raise PlanMismatch(f"{final} {why}; pass --overwrite to replace it (once the new table is complete)")
    else:
        out = staging
        old = layout.config_path(layout.table_dir(staging, table))
        if staging.exists() and (not old.is_file() or read_json(old) != wanted):
            shutil.rmtree(staging)  # an unfinished replacement of yet another plan
        log.info("%s: building the replacement in %s", final, layout.table_dir(staging, table))
    target = layout.table_dir(out, table)
    remove_stale_tmp(target)  # shards and markers whose atomic write a kill cut short
    remove_stale_tmp(layout.done_dir(target))
    check_plan(layout.config_path(target), plan, str(target))
    stage = make_stage(out)
    markers, skipped = run_stage(stage, tasks, executor or InlineExecutor(), on_done=on_done)
    if out != data:
        trash = data / f".{table}.old"
        if final.exists():
            os.replace(final, trash)
        os.replace(target, final)
        fsync_dir(data)
        shutil.rmtree(trash, ignore_errors=True)
        shutil.rmtree(staging, ignore_errors=True)
        log.info("%s: replaced by the table of this run", final)
    return markers, skipped

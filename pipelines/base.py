"""Stage base classes: one record type (:class:`mobjaverse.data.Clip`) flows through every stage.

A stage is a small configured class. The base :class:`Stage` handles what every stage needs: reading a
task's rows in batches (one Parquet row group at a time), turning rows into clips, catching per-clip
errors, counting outcomes per reason, timing, and the decisions log (one row of
``mobjaverse_schemas.DECISIONS_SCHEMA`` for every clip dropped or changed). The specialised bases reduce a new
stage to one method:

* :class:`Filter`: ``keep(clip) -> bool | (bool, reason) | (bool, reason, message[, metrics])``
* :class:`Transform`: ``transform(clip) -> Clip | (Clip, reason, message[, metrics])``
* :class:`DatasetStage`: ``plan(view) -> dict`` once over the whole input (dedupe, split, stats), then
  ``apply(clip) -> Clip | (Clip, reason, ...)`` per clip with ``self.plan_data`` loaded.

Any stage may drop a clip by raising :class:`Drop` (an :class:`~mobjaverse.data.InvalidData` raised
while building or processing a clip is a drop with its own reason too). A stage never knows which
executor runs it: it sees a batch of rows and returns rows.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mobjaverse import records
from mobjaverse.arrow_rows import ArrowRow
from mobjaverse.data import Clip, InvalidData
from mobjaverse_schemas import layout

from .plans import load_plan

log = logging.getLogger(__name__)

Metrics = dict[str, float]


class Drop(Exception):
    """Raised by a stage to drop the current clip with a reason code."""

    def __init__(self, reason: str, message: str = "", metrics: Metrics | None = None):
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message
        self.metrics = dict(metrics or {})


@dataclass
class Decision:
    """One row of the decisions table: a clip dropped, or kept and changed."""

    item_id: str
    kept: bool
    changed: bool
    reason: str
    message: str = ""
    metrics: Metrics = field(default_factory=dict)

    def to_row(self, stage: str) -> dict[str, Any]:
        metrics = sorted((str(k), float(v)) for k, v in self.metrics.items())
        return {
            "item_id": self.item_id,
            "item_kind": "clip",
            "stage": stage,
            "kept": self.kept,
            "changed": self.changed,
            "reason": self.reason,
            "message": self.message,
            "metrics": metrics,
        }


@dataclass
class TaskContext:
    """What a stage may know about where it runs: folders only, never the executor.

    Attributes:
        source_dir: the ingest output (``clips/``, ``assets/``, ``failures/``), for stages that need assets.
        run_dir: the curated output folder (all stages).
        stage_dir: this stage's output folder.
        input_dir: the folder this stage reads clips from (the previous stage's, or ``source_dir``).
        stage_dirs: ``name -> folder`` of every stage of the pipeline, in order (for stats).
    """

    source_dir: Path
    run_dir: Path
    stage_dir: Path
    input_dir: Path
    stage_dirs: dict[str, Path] = field(default_factory=dict)


def _as_decision(out: Any, default_reason: str) -> tuple[Any, str, str, Metrics]:
    """Normalise ``value | (value, reason[, message[, metrics]])``."""
    if isinstance(out, tuple):
        value = out[0]
        reason = out[1] if len(out) > 1 and out[1] else default_reason
        message = out[2] if len(out) > 2 and out[2] else ""
        metrics = dict(out[3]) if len(out) > 3 and out[3] else {}
        return value, reason, message, metrics
    return out, default_reason, "", {}


@dataclass
class Stage:
    """Base of every stage. Subclasses are dataclasses whose fields are the stage's options.

    Class attributes:
        name: the registry key and the default reason code for changes.
        streams: False for stages that run once in the driver and write no clips (stats).
        fusable: False for a stage that must read its input from a table and write its own (it then runs
            alone, never fused with its neighbours into one task: :meth:`Pipeline.segments`).
    """

    name: ClassVar[str] = "stage"
    streams: ClassVar[bool] = True
    fusable: ClassVar[bool] = True

    def __post_init__(self):
        self.context: TaskContext | None = None
        self.counts: Counter[str] = Counter()
        self.decisions: list[Decision] = []

    # -- configuration -------------------------------------------------------------------------
    @classmethod
    def from_config(cls, params: dict[str, Any]) -> Stage:
        """Build from a config mapping, rejecting unknown options with a clear message."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(f"stage {cls.name}: unknown option(s) {unknown}; known: {sorted(known)}")
        return cls(**params)

    def params(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def needs(self) -> dict[str, str]:
        """The optional modules this stage imports as configured: ``module -> the extra that installs it``.

        ``python -m mobjaverse_pipelines run`` and ``mobjaverse curate`` leave out a stage whose modules are not
        installed, with one warning naming the extra, recorded in ``pipeline.json`` and the report."""
        return {}

    def outside_dirs(self, run_dir: Path) -> list[Path]:
        """Folders outside the stage folder that the stage's tasks write (a side table kept across reruns).

        The runner removes the temporary files a killed run left in them before anything runs, as it does in
        the stage folders."""
        return []

    # -- hooks ---------------------------------------------------------------------------------
    def setup(self, context: TaskContext) -> None:
        """Called once per task before any row (open side tables, load a plan)."""
        self.context = context

    def row_to_clip(self, row: dict[str, Any]) -> Clip:
        """Build the clip of a raw row (binary columns still bytes). Override to see raw values. A row the stage
        before made of a clip (:class:`~mobjaverse.records.CheckedRow`, in a fused task) is not checked again."""
        return records.row_to_clip(records.decode(row), checked=isinstance(row, records.CheckedRow))

    def process(self, clip: Clip) -> tuple[Clip | None, Decision | None]:
        """Return the output clip (None when dropped) and the decision to log (None when unchanged)."""
        raise NotImplementedError

    def run_once(self, context: TaskContext) -> dict[str, Any]:
        """The whole work of a stage with ``streams = False``, run in the driver; returns a summary."""
        raise NotImplementedError

    @classmethod
    def preload(cls) -> None:
        """Import what :meth:`run_once` will need (a stage with ``streams = False``). The runner calls it in a
        background thread of the driver at the start of a run, while the workers run the streaming stages,
        so that the import is not paid at the end of the run, when nothing else runs beside it."""

    # -- the loop the executors call --------------------------------------------------------------
    def process_row(self, row: dict[str, Any]) -> dict[str, Any] | ArrowRow | None:
        """One raw row in, one row out (or None); counts and decisions are recorded on the stage.

        A row read by :func:`mobjaverse.arrow_rows.table_rows` whose clip comes back unchanged is returned as
        its :class:`~mobjaverse.arrow_rows.ArrowRow`, which the shard writer copies as it is.
        """
        item = str(row.get("clip_id"))
        try:
            clip = self.row_to_clip(row)
            out, decision = self.process(clip)
        except Drop as d:
            out, decision = None, Decision(item, False, False, d.reason, d.message, d.metrics)
        except InvalidData as e:
            out, decision = None, Decision(item, False, False, e.reason, e.message)
        except Exception as e:  # one bad clip must not stop a run over untrusted data
            log.warning("stage %s failed on %s", self.name, item, exc_info=True)
            out, decision = None, Decision(item, False, False, "stage_error", f"{type(e).__name__}: {e}")
        if decision is not None:
            self.decisions.append(decision)
            self.counts[("changed:" if decision.kept else "dropped:") + decision.reason] += 1
        if out is None:
            return None
        self.counts["kept"] += 1
        source = getattr(row, "source", None)
        if out is clip and source is not None and self._faithful_decode():
            return source  # unchanged: the input row itself, neither re-encoded nor copied
        return records.CheckedRow(records.clip_to_row(out))  # made of a clip built here: checked

    def _faithful_decode(self) -> bool:
        """Whether :meth:`row_to_clip` is the plain decoder, so that an unchanged clip *is* its input row
        (a stage that rebuilds or annotates clips while decoding, like ``validate_tree``, re-encodes)."""
        return type(self).row_to_clip is Stage.row_to_clip

    def process_batch(self, rows: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        for row in rows:
            self.counts["in"] += 1
            out = self.process_row(row)
            if out is not None:
                yield out

    def take_decisions(self) -> list[dict[str, Any]]:
        rows = [d.to_row(self.name) for d in self.decisions]
        self.decisions = []
        return rows


class Filter(Stage):
    """A stage that keeps or drops clips unchanged: implement :meth:`keep`."""

    def keep(self, clip: Clip) -> bool | tuple:
        raise NotImplementedError

    def process(self, clip):
        ok, reason, message, metrics = _as_decision(self.keep(clip), self.name)
        if ok:
            return clip, None
        return None, Decision(clip.clip_id, False, False, reason, message, metrics)


class Transform(Stage):
    """A stage that changes clips: implement :meth:`transform`.

    Return the same object to mean "unchanged" (no decision row), a new clip (logged as changed with the
    stage name as reason), ``(clip, reason, message, metrics)``, or ``(clip, None)`` for an annotation
    that is not worth a decision row (a bookkeeping meta key); raise :class:`Drop` to drop.
    """

    def transform(self, clip: Clip) -> Clip | tuple:
        raise NotImplementedError

    def process(self, clip):
        result = self.transform(clip)
        if isinstance(result, tuple) and len(result) == 2 and result[1] is None:
            return result[0], None
        out, reason, message, metrics = _as_decision(result, self.name)
        if out is clip:
            return clip, None
        return out, Decision(clip.clip_id, True, True, reason, message, metrics)


class DatasetStage(Transform):
    """A stage that needs a global view: :meth:`plan` runs once in the driver over the whole input.

    The plan is a JSON-able dict saved in the stage folder (``_plan.json``) before any task runs, so a
    resumed run reuses it and every task, on any executor, sees the same one as ``self.plan_data``.
    Per clip, :meth:`apply` works like :meth:`Transform.transform`.
    """

    #: the columns :meth:`plan` reads (through ``view.reader.read_column``; whole clips it reads only through
    #: :meth:`DatasetView.clips`), or None when it reads its input otherwise: then the stage can only start a
    #: segment. A stage that declares them may run fused after dataset stages that only drop clips by their
    #: plan (:meth:`planned_drops`) and change none of these columns: its plan is made over their input less
    #: the clips they will drop, which is their output (the clips it reads are handed through those stages)
    plan_columns: ClassVar[tuple[str, ...] | None] = None
    #: the columns of the clips :meth:`plan` reads (through :meth:`DatasetView.clips`) that it looks at (None:
    #: any): the clips are handed only through the stages fused before it that change one of these
    plan_clip_columns: ClassVar[tuple[str, ...] | None] = None
    #: the columns :meth:`apply` may change (None: any); a stage that drops clips only by its plan and changes
    #: no column a later dataset stage's plan reads lets that stage fuse after it
    changes_columns: ClassVar[tuple[str, ...] | None] = None

    def plan(self, view: DatasetView) -> dict[str, Any]:
        raise NotImplementedError

    def planned_drops(self, plan: dict[str, Any]) -> list[str] | None:
        """The ids of every clip :meth:`apply` drops under ``plan`` (by id: each row of such an id), or None when
        the plan does not say (the default: a dataset stage's output is then known only once it ran)."""
        return None

    def apply(self, clip: Clip) -> Clip | tuple:
        return clip

    def setup(self, context: TaskContext) -> None:
        super().setup(context)
        self.plan_data = load_plan(context.stage_dir)
        self.prepare(self.plan_data)

    def prepare(self, plan: dict[str, Any]) -> None:
        """Turn the loaded plan into fast lookups (sets, dicts) once per task."""

    def transform(self, clip):
        return self.apply(clip)


class DatasetView:
    """Read-only access to a stage's whole input for :meth:`DatasetStage.plan`, streaming by columns.

    With ``dropped`` (the clip ids that stages fused before this one drop by their plans), the view is of
    their output: the input less those clips, in the same order, and only the stage's ``plan_columns`` can be
    read (its declaration is what lets it fuse, so reading anything else is an error, not a silent mistake).
    """

    def __init__(
        self,
        context: TaskContext,
        dropped: list[str] | None = None,
        columns: tuple[str, ...] | None = None,
        executor=None,
        before: list | tuple = (),
    ):
        from mobjaverse.shards import ShardReader

        self.context = context
        self.executor = executor
        self.reader = ShardReader(context.input_dir, "clips")
        self._before = list(before)
        if dropped is not None:
            self.reader = _KeptRows(self.reader, dropped, columns or ())

    def clips(self) -> ClipSource:
        """The view's clips by position (picklable, for a plan's pieces on the workers): with stages fused
        before this one (``before``, their plans made), each clip as they hand it on, so that it is what their
        output table holds."""
        keep = getattr(self.reader, "positions", None)
        return ClipSource(str(self.context.input_dir), self._before, keep() if keep is not None else None)

    def map(self, fn, items) -> list:
        """``[fn(item) for item in items]``, run on the run's workers (the executor's processes, where the
        compiled kernels are loaded already) when there is more than one item: for a plan whose work falls
        apart into independent pieces. ``fn`` is a module-level function and items are picklable; results
        come back in the order of ``items``. A piece whose worker died is an error naming it."""
        from mobjaverse.tasks import WorkerLost

        items = list(items)
        if self.executor is None or len(items) < 2:
            return [fn(it) for it in items]
        results: dict[int, Any] = {}
        for (k, _, _), r in self.executor.map_unordered(_call_piece, [(k, fn, it) for k, it in enumerate(items)]):
            if isinstance(r, WorkerLost):
                raise RuntimeError(
                    f"stage {self.context.stage_dir.name}: a worker died planning piece {k} of "
                    f"{len(items)}: {r.message}"
                )
            results[k] = r
        return [results[k] for k in range(len(items))]

    def __len__(self) -> int:
        return len(self.reader)

    def column(self, name: str) -> list:
        """One column over all shards, in dataset order."""
        if len(self.reader) == 0:
            return []
        return self.reader.read_column(name).to_pylist()

    def clip(self, clip_id: str) -> Clip:
        return self.reader.clip(clip_id)


class _KeptRows:
    """The columns of a :class:`~mobjaverse.shards.ShardReader`'s table less the rows of some clip ids."""

    def __init__(self, reader, dropped: list[str], columns: tuple[str, ...]):
        import numpy as np
        import pyarrow as pa
        import pyarrow.compute as pc

        self._reader, self._columns = reader, frozenset(columns)
        self._keep, self._n = pa.array([], pa.bool_()), 0
        if len(reader):
            ids = reader.read_column("clip_id")
            self._keep = pc.invert(pc.is_in(ids, value_set=pa.array(dropped, pa.string())))
            self._n = int(np.count_nonzero(self._keep.to_numpy(zero_copy_only=False)))

    def __len__(self) -> int:
        return self._n

    def positions(self):
        """The input positions of the kept rows, in order (``int64``)."""
        import numpy as np

        return np.flatnonzero(self._keep.to_numpy(zero_copy_only=False)).astype(np.int64)

    def read_column(self, name: str):
        if name not in self._columns:
            raise KeyError(
                f"column {name!r} is not among the stage's plan_columns {sorted(self._columns)}: a stage "
                f"fused after others plans over the columns it declared only"
            )
        return self._reader.read_column(name).filter(self._keep)


def _call_piece(piece):
    """One piece of :meth:`DatasetView.map` in a worker: ``(index, fn, item) -> fn(item)``."""
    _, fn, item = piece
    return fn(item)


#: the stages a :class:`ClipSource` hands clips through, built once per process: ``(stage folder, stage) ->
#: (its plan's size and time, the stage)`` (the plans of a running segment do not change; a new one has another
#: time, and replaces the stage built with the old one)
_BUILT: dict[tuple[str, str], tuple[Any, Stage]] = {}


@lru_cache(maxsize=1)
def _float32_columns() -> tuple[str, ...]:
    import pyarrow as pa

    from mobjaverse_schemas import CLIP_SCHEMA

    return tuple(f.name for f in CLIP_SCHEMA if pa.types.is_floating(f.type) and f.type.bit_width < 64)


def as_stored(row):
    """``row`` as the next stage would read it back from the clip table: a row a stage built (a dict) gets its
    scalar floats rounded to the schema's float32, as Parquet stores them; a row read from a table (passed on
    unchanged) is already so. Arrays are bytes either way and decode to the same values."""
    if not isinstance(row, dict):
        return row
    for k in _float32_columns():
        v = row.get(k)
        if v is not None:
            row[k] = float(np.float32(v))
    return row


class ClipSource:
    """The clips of a stage's input by position, each handed through the stages fused before it (the
    :class:`~mobjaverse_pipelines.tasks.CurationStage` of each, rebuilt with its plan in the process that reads),
    as a fused task hands a clip from stage to stage: the clip is the one their output table holds. Picklable:
    it holds folders and options, not clips; shards are read without memory-mapping, two open at most (a plan
    reads clips from all over the table).

    Args:
        folder: the input folder (its ``clips/`` table).
        before: the stages fused before the reading one, in order.
        positions: the input positions of the view's rows (a view less dropped clips), or None (all rows).
    """

    def __init__(self, folder: str, before: list | tuple = (), positions=None):
        self.folder, self.before, self.positions = folder, list(before), positions
        self._reader = None

    def __getstate__(self):
        return {**self.__dict__, "_reader": None}

    def __len__(self) -> int:
        return len(self._open()) if self.positions is None else len(self.positions)

    def _open(self):
        if self._reader is None:
            from mobjaverse.shards import ShardReader

            self._reader = ShardReader(self.folder, "clips", memory_map=False, open_files=2)
        return self._reader

    def _stages(self) -> list[Stage]:
        out = []
        for cs in self.before:
            plan = layout.plan_path(cs.context.stage_dir)
            st = plan.stat() if plan.exists() else None
            key, stamp = (str(cs.context.stage_dir), cs.key), None if st is None else (st.st_size, st.st_mtime_ns)
            if key not in _BUILT or _BUILT[key][0] != stamp:
                _BUILT[key] = (stamp, cs.build())
            out.append(_BUILT[key][1])
        return out

    def clip(self, position: int) -> Clip:
        """The clip at ``position`` of the view, as the stages before hand it on (InvalidData when one of them
        drops it: a clip no stage after them sees)."""
        i = int(position) if self.positions is None else int(self.positions[int(position)])
        if not self.before:
            return self._open().clip(i)
        row: Any = self._open().raw_row(i)
        for st in self._stages():
            out = st.process_row(row)
            decisions, st.decisions = st.decisions, []
            st.counts.clear()
            if out is None:
                d = decisions[-1] if decisions else None
                why = f"{d.reason}: {d.message}" if d is not None else "dropped"
                raise InvalidData("dropped_before", f"clip at {i} dropped by stage {st.name} ({why})")
            row = as_stored(out)  # a dict: the raw row read here is no Arrow row to pass through
        return records.row_to_clip(records.decode(row), checked=isinstance(row, records.CheckedRow))

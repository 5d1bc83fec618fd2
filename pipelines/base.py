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
from pathlib import Path
from typing import Any, ClassVar

from mobjaverse import records
from mobjaverse.arrow_rows import ArrowRow
from mobjaverse.data import Clip, InvalidData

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

    # -- hooks ---------------------------------------------------------------------------------
    def setup(self, context: TaskContext) -> None:
        """Called once per task before any row (open side tables, load a plan)."""
        self.context = context

    def row_to_clip(self, row: dict[str, Any]) -> Clip:
        """Build the clip of a raw row (binary columns still bytes). Override to see raw values."""
        return records.row_to_clip(records.decode(row))

    def process(self, clip: Clip) -> tuple[Clip | None, Decision | None]:
        """Return the output clip (None when dropped) and the decision to log (None when unchanged)."""
        raise NotImplementedError

    def run_once(self, context: TaskContext) -> dict[str, Any]:
        """The whole work of a stage with ``streams = False``, run in the driver; returns a summary."""
        raise NotImplementedError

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
        return records.clip_to_row(out)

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

    def plan(self, view: DatasetView) -> dict[str, Any]:
        raise NotImplementedError

    def apply(self, clip: Clip) -> Clip | tuple:
        return clip

    def setup(self, context: TaskContext) -> None:
        super().setup(context)
        from .tasks import load_plan  # late: tasks imports this module

        self.plan_data = load_plan(context.stage_dir)
        self.prepare(self.plan_data)

    def prepare(self, plan: dict[str, Any]) -> None:
        """Turn the loaded plan into fast lookups (sets, dicts) once per task."""

    def transform(self, clip):
        return self.apply(clip)


class DatasetView:
    """Read-only access to a stage's whole input for :meth:`DatasetStage.plan`, streaming by columns."""

    def __init__(self, context: TaskContext):
        from mobjaverse.shards import ShardReader

        self.context = context
        self.reader = ShardReader(context.input_dir, "clips")

    def __len__(self) -> int:
        return len(self.reader)

    def column(self, name: str) -> list:
        """One column over all shards, in dataset order."""
        if len(self.reader) == 0:
            return []
        return self.reader.read_column(name).to_pylist()

    def clip(self, clip_id: str) -> Clip:
        return self.reader.clip(clip_id)

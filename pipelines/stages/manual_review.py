"""Manual review (stage 4): apply the reviewers' decisions from the review app's database.

``mobjaverse review CURATED`` records decisions in ``CURATED/review/review.sqlite`` (see docs/review.md);
this stage reads them once per run (the plan) and drops every rejected clip. A clip is rejected when any
of its reviewers rejected it; a clip nobody has finished reviewing follows ``policy``:

* ``keep`` (default): kept, so a pipeline without reviews completes as before;
* ``drop``: dropped as ``manual_unreviewed``;
* ``hold``: the stage reports how many clips are pending and does not complete (the run stops with
  :class:`ReviewPending`) until the queue is done.

The stage's fingerprint includes the decisions, so rerunning the pipeline after more reviews (``make
curate``) applies them: this stage and the ones after it are redone, the stages before are not.

The split stage runs after this one in the default pipeline, so the splits are planned over the clips reviewers
kept. In a config that splits before the review, a review that drops every clip of a split says so: a warning
in the log and in the report (the plan's ``warnings``), and the decision rows of those clips end with ``split
<name> is left without clips``.

Reason codes: ``manual_reject`` (drop; the message is ``<reason>: <note> (reviewer <name>)``),
``manual_unreviewed`` (drop, policy ``drop`` only).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from ..base import DatasetStage, DatasetView, Drop, TaskContext

log = logging.getLogger(__name__)

POLICIES = ("hold", "keep", "drop")


class ReviewPending(RuntimeError):
    """Policy ``hold`` and clips still wait for a reviewer: the stage does not complete."""


@dataclass
class ManualReview(DatasetStage):
    """Drop the clips reviewers rejected; unreviewed clips follow ``policy``.

    Attributes:
        policy: ``hold`` | ``keep`` | ``drop`` for clips whose review is not finished.
        database: the review database; relative paths are under the curated folder
            (default ``review/review.sqlite``, where ``mobjaverse review CURATED`` writes).
    """

    name = "manual_review"
    keeps_input = True  # the runner keeps the reviewed clips, so new decisions can be applied again
    #: the runner redoes this stage (and those after it) when :meth:`external_state` changes
    refresh_on_change: ClassVar[bool] = True
    #: it drops clips by its plan only and changes no column, so the split's plan can be made over its output
    #: before the two run as one segment
    changes_columns: ClassVar[tuple[str, ...]] = ()
    policy: str = "keep"
    database: str = "review/review.sqlite"

    def __post_init__(self):
        super().__post_init__()
        if self.policy not in POLICIES:
            raise ValueError(f"stage manual_review: policy must be one of {POLICIES}, not {self.policy!r}")

    def db_path(self, context: TaskContext) -> Path:
        p = Path(self.database)
        return p if p.is_absolute() else context.run_dir / p

    def _verdicts(self, context: TaskContext) -> dict[str, dict[str, Any]]:
        from ..review.db import final_verdicts

        path = self.db_path(context)
        if not path.is_file():
            return {}
        return final_verdicts(path)[0]

    def external_state(self, context: TaskContext) -> str:
        """A digest of the finished reviews: when it changes, the stage's earlier output is stale."""
        blob = json.dumps(sorted(self._verdicts(context).items()), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:32]

    def plan(self, view: DatasetView) -> dict[str, Any]:
        verdicts = self._verdicts(view.context)
        rejects: dict[str, Any] = {}
        pending: list[str] = []  # held only where the plan lists them (policy drop)
        clips = unreviewed = 0
        # per split (where an earlier stage split the clips): clips in, and the dropped ones by id
        split_in: Counter = Counter()
        split_of_dropped: dict[str, str] = {}
        # the ids a batch at a time: the driver holds the reviewed clips and the plan, not every clip id
        for batch in view.reader.iter_batches(columns=["clip_id", "split"]) if len(view) else ():
            for c, sp in zip(batch.column(0).to_pylist(), batch.column(1).to_pylist(), strict=True):
                clips += 1
                if sp is not None:
                    split_in[sp] += 1
                if c not in verdicts:
                    unreviewed += 1
                    if self.policy == "drop":
                        pending.append(c)
                        split_of_dropped[c] = sp
                elif verdicts[c].get("verdict") == "reject":
                    rejects[c] = verdicts[c]
                    split_of_dropped[c] = sp
        log.info(
            "manual_review: %d clips, %d rejected, %d accepted, %d pending (policy %s)",
            clips,
            len(rejects),
            clips - len(rejects) - unreviewed,
            unreviewed,
            self.policy,
        )
        if unreviewed and self.policy == "hold":
            raise ReviewPending(
                f"manual_review: {unreviewed} of {clips} clips are not reviewed yet (policy "
                f"hold); review them with `mobjaverse review {view.context.run_dir}` and rerun, or "
                f"set policy keep or drop"
            )
        dropped = Counter(sp for sp in split_of_dropped.values() if sp is not None)
        emptied = sorted(sp for sp, n in dropped.items() if n >= split_in[sp])
        warnings = [
            f"the review drops all {split_in[sp]} clip(s) of split {sp}, which is now empty; "
            f"run the split stage after manual_review (the default order) to plan the splits over the reviewed clips"
            for sp in emptied
        ]
        for w in warnings:
            log.warning("manual_review: %s", w)
        plan = {
            "rejects": rejects,
            "pending": pending,
            "counts": {"clips": clips, "rejected": len(rejects), "pending": unreviewed},
            # the clips whose drop empties their split: their decision rows say so
            "emptied": {c: sp for c, sp in split_of_dropped.items() if sp in emptied},
        }
        return {**plan, "warnings": warnings} if warnings else plan

    def planned_drops(self, plan: dict[str, Any]) -> list[str]:
        return [*plan["rejects"], *plan["pending"]]

    def prepare(self, plan: dict[str, Any]) -> None:
        self._rejects = plan["rejects"]
        self._pending = set(plan["pending"])
        self._emptied = plan.get("emptied", {})

    def apply(self, clip):
        sp = self._emptied.get(clip.clip_id)
        empties = f"; split {sp} is left without clips" if sp else ""
        r = self._rejects.get(clip.clip_id)
        if r is not None:
            note = f": {r['note']}" if r.get("note") else ""
            raise Drop("manual_reject", f"{r['reason']}{note} (reviewer {r['reviewer']}){empties}")
        if clip.clip_id in self._pending:
            raise Drop("manual_unreviewed", f"no reviewer finished this clip (policy drop){empties}")
        return clip

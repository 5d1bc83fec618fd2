"""``mobjaverse review export``: the review database's decisions as a Parquet table.

The table's schema is ``mobjaverse_schemas.REVIEWS_SCHEMA``.
"""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from mobjaverse.tasks.markers import record_files
from mobjaverse_schemas.tables import REVIEWS_SCHEMA

from .db import ReviewDB


def _ts(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, UTC)


def export_decisions(db: ReviewDB, out: str | Path, include_undone: bool = False) -> int:
    """Write the decisions (undone ones too with ``include_undone``) to ``out``; returns the row count."""
    rows = db.decisions(include_undone=include_undone)
    table = pa.Table.from_pylist(
        [
            {
                "decision_id": r["id"],
                "clip_id": r["clip_id"],
                "reviewer": r["reviewer"],
                "verdict": r["verdict"],
                "reason": r["reason"],
                "note": r["note"],
                "created": _ts(r["created"]),
                "undone": _ts(r["undone"]),
            }
            for r in rows
        ],
        schema=REVIEWS_SCHEMA,
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, out)
    record_files(out.parent, [out], out.name)  # so that `mobjaverse verify` checks it
    return len(rows)

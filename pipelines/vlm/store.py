"""The ``vlm_verdicts`` table: every verdict, kept across reruns, so no clip is asked about twice.

A verdict is keyed by ``(clip_id, judge, prompt_version)``. The store is a folder (by default
``<curated>/vlm_verdicts/``, outside the stage folders, so it survives a stage folder removed to change
an option) holding:

* ``part-*.parquet``: finished shards in ``mobjaverse_schemas.VLM_VERDICTS_SCHEMA``, written atomically;
* ``journal-*.jsonl``: verdicts of a task still running, one JSON line each, flushed and fsynced as each
  answer arrives, so a killed run keeps every answer it got (a torn last line is ignored).

:meth:`VerdictStore.compact` turns the writer's journal into a Parquet shard (the stage calls it after each
batch of clips); a journal left by a killed run is read as it is. A shard's temporary file that a kill left
is removed by the runner before the next run starts (:meth:`~mobjaverse_pipelines.base.Stage.outside_dirs`).
"""

from __future__ import annotations

import json
import logging
import os
import uuid
from pathlib import Path

from mobjaverse.tasks.atomic import commit, tmp_name
from mobjaverse.tasks.markers import record_files

from .judges import Verdict

log = logging.getLogger(__name__)


def _key(v: Verdict) -> tuple[str, str, str]:
    return (v.clip_id, v.judge, v.prompt_version)


class VerdictStore:
    """Read every stored verdict of ``folder``; :meth:`add` appends to this writer's own journal."""

    def __init__(self, folder: str | os.PathLike, writer: str | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.writer = writer or uuid.uuid4().hex[:12]
        self._fh = None
        self._new_journal()
        self.verdicts: dict[tuple[str, str, str], Verdict] = {}
        self._load()

    def _new_journal(self) -> None:
        self.journal = self.folder / f"journal-{self.writer}-{uuid.uuid4().hex[:12]}.jsonl"

    def _load(self) -> None:
        import pyarrow.parquet as pq

        for f in sorted(self.folder.glob("part-*.parquet")):
            for row in pq.read_table(f).to_pylist():
                v = Verdict.from_row(row)
                self.verdicts[_key(v)] = v
        for f in sorted(self.folder.glob("journal-*.jsonl")):
            with open(f) as fh:
                for line in fh:
                    try:
                        v = Verdict(**json.loads(line))
                    except (ValueError, TypeError):
                        continue  # a line a kill cut short
                    self.verdicts[_key(v)] = v

    def get(self, clip_id: str, judge: str, prompt_version: str) -> Verdict | None:
        return self.verdicts.get((clip_id, judge, prompt_version))

    def add(self, v: Verdict) -> None:
        """Store a final verdict durably (non-final ones, service failures, are not stored)."""
        if not v.final:
            return
        self.verdicts[_key(v)] = v
        if self._fh is None:
            self._fh = open(self.journal, "a")
        d = {k: getattr(v, k) for k in Verdict.__dataclass_fields__}
        self._fh.write(json.dumps(d, default=float) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def compact(self) -> Path | None:
        """Write this writer's journal as a Parquet shard and remove the journal; returns the shard."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from mobjaverse_schemas.tables import VLM_VERDICTS_SCHEMA

        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if not self.journal.exists():
            return None
        rows = []
        with open(self.journal) as fh:
            for line in fh:
                try:
                    rows.append(Verdict(**json.loads(line)).to_row())
                except (ValueError, TypeError):
                    continue
        out = self.folder / f"part-{self.journal.stem[len('journal-') :]}.parquet"
        tmp = tmp_name(out)
        try:
            pq.write_table(pa.Table.from_pylist(rows, schema=VLM_VERDICTS_SCHEMA), tmp)
            commit(tmp, out)  # durable before the journal it replaces goes
        finally:
            tmp.unlink(missing_ok=True)
        record_files(self.folder, [out], out.stem)  # so that `mobjaverse verify` checks the shard
        self.journal.unlink()
        self._new_journal()
        return out

    def close(self) -> None:
        self.compact()


def read_verdicts(folder: str | os.PathLike) -> list[Verdict]:
    """Every verdict stored in ``folder`` (shards and journals)."""
    if not Path(folder).is_dir():
        return []
    s = VerdictStore.__new__(VerdictStore)
    s.folder, s.verdicts = Path(folder), {}
    s._load()
    return list(s.verdicts.values())

"""The fast stage path (zero-copy rows, unchanged rows passed through, compiled FK) writes the same bytes as
the plain one (rows as dicts of bytes, every clip re-encoded, FK in numpy) on generated clips."""

from __future__ import annotations

import hashlib
import pickle

import numpy as np
import pyarrow.parquet as pq
import pytest

from mobjaverse import arrow_rows, records
from mobjaverse.shards import named, open_shard
from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
from mobjaverse_pipelines import tasks as curation_tasks

#: rendering stages are tested on their own (docs/render.md); the maths and storage stages all run here
SKIP = ("vlm_filter", "render", "bind_textures")


def _plain_rows(task):
    """The plain path: rows as ``to_pylist`` gives them (binary columns as bytes), so every clip is re-encoded."""
    pf = open_shard(task.file)
    for g in range(*task.groups):
        with named(task.file):
            yield pf.read_row_group(g, use_threads=False).to_pylist()


def _tables(run):
    return {
        str(f.relative_to(run)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(run.rglob("*.parquet"))
        if not any(p.startswith(".") for p in f.relative_to(run).parts)
    }


def _pipeline() -> Pipeline:
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    p.rows_per_task = 6
    p.keep_intermediate = True  # every stage's table is compared, not only the last one
    p.stages = [s for s in p.stages if s.key not in SKIP]
    return p


def test_fast_path_writes_the_same_bytes_as_the_plain_path(tmp_path, monkeypatch):
    src = tmp_path / "ingest"
    make_dataset(src, num_clips=36, num_joints=14, num_frames=30, seed=3, clips_per_shard=20, row_group_rows=4)
    fast = tmp_path / "fast"
    _pipeline().run(src, fast, LocalExecutor(1), progress=False)
    monkeypatch.setattr(curation_tasks, "read_task_rows", _plain_rows)
    monkeypatch.setenv("MOBJAVERSE_NO_JIT", "1")
    plain = tmp_path / "plain"
    _pipeline().run(src, plain, LocalExecutor(1), progress=False)
    a, b = _tables(fast), _tables(plain)
    assert len(a) > 20 and a.keys() == b.keys()
    assert a == b
    # and the run did pass rows through: stages after validate_tree keep most clips unchanged
    assert pq.read_table(fast / "clips").num_rows > 10


def test_table_rows_decode_like_records():
    """Zero-copy row dicts hold what decoding the bytes gives; odd-sized blobs stay bytes for the decoder."""
    import pyarrow as pa

    from mobjaverse import synthetic
    from mobjaverse_schemas import SCHEMAS

    rows = [records.clip_to_row(synthetic.make_clip(i, num_joints=5, num_frames=7)) for i in range(3)]
    rows[1]["source_frames"] = None
    rows[2]["offsets"] = rows[2]["offsets"][:-1]  # not a whole number of float32 values
    table = pa.Table.from_pylist(rows, schema=SCHEMAS["clips"])
    got = arrow_rows.table_rows(table)
    for want, row in zip(table.to_pylist(), got, strict=True):
        assert row.keys() == want.keys()
        for k, v in want.items():
            if isinstance(v, bytes) and k in records.ARRAY_COLUMNS and len(v) % 4 == 0:
                assert not row[k].flags.writeable and row[k].tobytes() == v
            else:
                assert row[k] == v
    assert isinstance(got[2]["offsets"], bytes)
    with pytest.raises(ValueError):
        records.decode(got[2])
    src = got[1].source
    assert src.table is table and src.index == 1
    assert src.nbytes == sum(len(v) for v in rows[1].values() if isinstance(v, bytes))
    # pickled (a crash-isolated stage sends rows to a process of its own): the row alone travels, and decodes the same
    back = pickle.loads(pickle.dumps(got[1]))
    assert back.source.table.to_pylist() == table.slice(1, 1).to_pylist() and back.source.index == 0
    assert all(
        np.array_equal(back[k], got[1][k]) if isinstance(got[1][k], np.ndarray) else back[k] == got[1][k]
        for k in got[1]
    )

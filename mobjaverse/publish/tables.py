"""The published clip table: ``data/<split>-NNNNN-of-MMMMM.parquet`` per split, plus ``meta/info.json``.

Rows are the curated clip table's, unchanged but for ``source_path``, which is made relative to the
sources' common folder (a published file names no path of the machine that built it). Arrays stay raw
little-endian float32 blobs (the fast default, see docs/dataset.md); with ``lists`` every motion array is
also written as a nested list column ``<name>_list`` of fixed-size lists (``list<fixed_size_list<float32,
k>>``, one entry per row of the array flattened to two dimensions) that SQL engines, polars and the Hub's
viewer read without decoding bytes.
"""

from __future__ import annotations

import math
import os
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mobjaverse_schemas import CLIP_SCHEMA, SCHEMA_VERSION

from ..records import ARRAY_COLUMNS
from ..shards import ShardReader

#: Array columns that also get a nested-list copy with ``lists``: column -> size of the innermost list.
LIST_COLUMNS = {"rest_positions": 3, "rest_rotations": 4, "rotations": 4, "offsets": 3, "joint_skin_weight": 1}
UNSPLIT = "unsplit"
#: Rows per Parquet row group: small groups let the Hub's viewer and random readers fetch a few rows cheaply.
ROW_GROUP_ROWS = 64


@dataclass
class SplitStats:
    clips: int = 0
    frames: int = 0
    bytes_estimate: int = 0
    topologies: set = field(default_factory=set)
    files: list[str] = field(default_factory=list)


def _common_root(paths: list[str]) -> str:
    """The folder all local ``paths`` share ('' when they share none or are URLs)."""
    local = [p for p in paths if "://" not in p]
    if not local or len(local) != len(paths):
        return ""
    try:
        root = os.path.commonpath([os.path.dirname(os.path.abspath(p)) for p in local])
    except ValueError:
        return ""
    return root


def relative_source(path: str, root: str) -> str:
    """``path`` relative to ``root`` in POSIX form (URLs and paths outside ``root`` keep their file name)."""
    if "://" in path:
        return path
    if root:
        rel = os.path.relpath(os.path.abspath(path), root)
        if not rel.startswith(".."):
            return PurePosixPath(Path(rel)).as_posix()
    return Path(path).name


def list_schema(schema: pa.Schema) -> pa.Schema:
    """``schema`` with a ``<name>_list`` column after each array column of :data:`LIST_COLUMNS`."""
    fields = []
    for f in schema:
        fields.append(f)
        if f.name in LIST_COLUMNS:
            k = LIST_COLUMNS[f.name]
            inner = pa.list_(pa.float32()) if k == 1 else pa.list_(pa.list_(pa.float32(), k))
            dims = ARRAY_COLUMNS[f.name][1]
            doc = (
                f"{f.name} as a list of {dims[0]} values"
                if k == 1
                else f"{f.name} as nested lists: the {' x '.join(dims)} array as rows of {k}"
            )
            fields.append(pa.field(f"{f.name}_list", inner, nullable=f.nullable, metadata={"doc": doc}))
    return pa.schema(fields, metadata=schema.metadata)


def _as_lists(arr: pa.Array, k: int) -> pa.Array:
    """A binary column of float32 blobs to ``list<fixed_size_list<float32, k>>`` (``list<float32>`` for 1)."""
    if isinstance(arr, pa.ChunkedArray):
        arr = pa.concat_arrays(arr.chunks) if arr.num_chunks != 1 else arr.chunks[0]
    arr = arr.cast(pa.binary())
    offs = np.frombuffer(arr.buffers()[1], np.int32, count=len(arr) + 1, offset=arr.offset * 4)
    data = arr.buffers()[2]
    lo, hi = int(offs[0]), int(offs[-1])
    flat = np.frombuffer(data, dtype="<f4", count=(hi - lo) // 4, offset=lo) if hi > lo else np.zeros(0, "<f4")
    values: pa.Array = pa.array(flat, type=pa.float32())
    step = 4 * k
    if np.any((offs - lo) % step):
        raise ValueError(f"an array blob is not a whole number of rows of {k} float32 values")
    if k > 1:
        values = pa.FixedSizeListArray.from_arrays(values, k)
    list_offsets = pa.array(((offs - lo) // step).astype(np.int32))
    mask = arr.is_null() if arr.null_count else None
    return pa.ListArray.from_arrays(list_offsets, values, mask=mask)


def _rewrite(batch: pa.RecordBatch, root: str, lists: bool, schema: pa.Schema) -> pa.RecordBatch:
    cols: dict[str, pa.Array] = {}
    for name in batch.schema.names:
        cols[name] = batch.column(name)
    cols["source_path"] = pa.array([relative_source(p, root) for p in cols["source_path"].to_pylist()], pa.string())
    if lists:
        for name, k in LIST_COLUMNS.items():
            cols[f"{name}_list"] = _as_lists(cols[name], k)
    return pa.RecordBatch.from_arrays([cols[f.name] for f in schema], schema=schema)


def scan(clips_root: Path, splits: list[str] | None) -> tuple[dict[str, SplitStats], str, list[str]]:
    """Per-split counts of the clip table (light columns only), the sources' common root, and all split names."""
    r = ShardReader(clips_root, "clips", columns=["split", "num_frames", "num_joints", "topology_hash", "source_path"])
    stats: dict[str, SplitStats] = defaultdict(SplitStats)
    paths: list[str] = []
    for b in r.iter_batches():
        d = b.to_pydict()
        paths += d["source_path"]
        for s, t, j, h in zip(d["split"], d["num_frames"], d["num_joints"], d["topology_hash"], strict=True):
            st = stats[s or UNSPLIT]
            st.clips += 1
            st.frames += t
            st.bytes_estimate += 28 * t * j + 40 * j + 400
            st.topologies.add(h)
    order = {"train": 0, "val_seen": 1, "val_unseen": 2, "validation": 3, "test": 4}
    names = sorted(stats, key=lambda s: (order.get(s, 9), s))
    stats = defaultdict(SplitStats, {s: stats[s] for s in names})
    if splits:
        unknown = [s for s in splits if s not in stats]
        if unknown:
            raise ValueError(f"unknown split(s) {unknown}; {clips_root} has {names}")
        stats = defaultdict(SplitStats, {s: stats[s] for s in splits})
    return dict(stats), _common_root(paths), names


def write_splits(
    clips_root: Path,
    out: Path,
    stats: dict[str, SplitStats],
    root: str,
    lists: bool = False,
    max_file_bytes: int = 512 << 20,
    compression: str = "zstd",
    progress=None,
) -> pa.Schema:
    """Stream the clip table into ``out/data/<split>-NNNNN-of-MMMMM.parquet``; fills ``stats[split].files``."""
    schema = list_schema(CLIP_SCHEMA) if lists else CLIP_SCHEMA
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    factor = 2 if lists else 1
    nfiles = {s: max(1, math.ceil(st.bytes_estimate * factor / max_file_bytes)) for s, st in stats.items()}
    per_file = {s: math.ceil(st.clips / nfiles[s]) for s, st in stats.items()}
    writers: dict[str, pq.ParquetWriter] = {}
    written: Counter = Counter()

    def writer_for(split: str) -> pq.ParquetWriter:
        k = written[split] // per_file[split]
        name = f"{split}-{k:05d}-of-{nfiles[split]:05d}.parquet"
        w = writers.get(split)
        if w is not None and w.where.endswith(name):
            return w
        if w is not None:
            w.close()
        path = data / name
        stats[split].files.append(f"data/{name}")
        w = writers[split] = pq.ParquetWriter(str(path), schema, compression=compression)
        return w

    reader = ShardReader(clips_root, "clips")
    try:
        for batch in reader.iter_batches():
            split_col = [s or UNSPLIT for s in batch.column("split").to_pylist()]
            for split in stats:
                idx = [i for i, s in enumerate(split_col) if s == split]
                while idx:
                    room = per_file[split] - written[split] % per_file[split]
                    take, idx = idx[:room], idx[room:]
                    part = _rewrite(batch.take(pa.array(take, pa.int32())), root, lists, schema)
                    writer_for(split).write_batch(part, row_group_size=ROW_GROUP_ROWS)
                    written[split] += len(take)
                    if progress is not None:
                        progress.update(len(take))
    finally:
        for w in writers.values():
            w.close()
    return schema


def info(stats: dict[str, SplitStats], schema: pa.Schema, lists: bool, version: str) -> dict[str, Any]:
    """``meta/info.json``: splits, files, and every column's type, with dtype and shape formula for arrays."""
    columns: dict[str, Any] = {}
    for f in schema:
        m = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
        entry: dict[str, Any] = {"type": str(f.type), "nullable": f.nullable, "doc": m.get("doc", "")}
        if f.name in ARRAY_COLUMNS:
            dtype, dims = ARRAY_COLUMNS[f.name]
            entry.update(
                encoding="raw bytes, little-endian, row-major (C order)",
                dtype=dtype,
                shape=[int(d) if d.isdigit() else d for d in dims],
                shape_formula="(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")",
            )
        elif f.name.endswith("_list") and f.name[:-5] in LIST_COLUMNS:
            dtype, dims = ARRAY_COLUMNS[f.name[:-5]]
            k = LIST_COLUMNS[f.name[:-5]]
            rows = " * ".join(d for d in dims[:-1]) if k > 1 else " * ".join(dims)
            entry.update(
                dtype=dtype,
                shape=[int(d) if d.isdigit() else d for d in dims],
                shape_formula="(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")",
                list_length=rows,
                inner_length=k,
            )
        columns[f.name] = entry
    return {
        "format": "mobjaverse clip table",
        "schema_version": SCHEMA_VERSION,
        "mobjaverse_version": version,
        "conventions": "metres, Y up, right-handed; quaternions (w, x, y, z); local rotations and elastic offsets "
        "relative to each joint's rest frame (see the dataset card)",
        "lists": lists,
        "splits": {
            s: {"clips": st.clips, "frames": st.frames, "topologies": len(st.topologies), "files": st.files}
            for s, st in stats.items()
        },
        "columns": columns,
    }


def write_assets(
    curated: Path,
    out: Path,
    asset_ids: set[str],
    root: str,
    max_file_bytes: int = 512 << 20,
    compression: str = "zstd",
) -> tuple[list[str], int]:
    """The asset rows the published clips use into ``out/assets/assets-NNNNN-of-MMMMM.parquet``: the files and
    the number of rows (clips without an asset row, such as skeleton-only sources, have none)."""
    reader = ShardReader(curated, "assets")
    folder = out / "assets"
    folder.mkdir(parents=True, exist_ok=True)
    parts: list[Path] = []
    writer, size, rows = None, 0, 0
    try:
        for batch in reader.iter_batches():
            ids = batch.column("asset_id").to_pylist()
            keep = [i for i, a in enumerate(ids) if a in asset_ids]
            if not keep:
                continue
            part = batch.take(pa.array(keep, pa.int32()))
            paths = [relative_source(p, root) for p in part.column("source_path").to_pylist()]
            part = part.set_column(part.schema.get_field_index("source_path"), "source_path", pa.array(paths))
            if writer is None or size > max_file_bytes:
                if writer is not None:
                    writer.close()
                parts.append(folder / f".part-{len(parts):05d}.parquet")
                writer, size = pq.ParquetWriter(str(parts[-1]), part.schema, compression=compression), 0
            writer.write_batch(part, row_group_size=16)
            size += part.nbytes
            rows += part.num_rows
    finally:
        if writer is not None:
            writer.close()
    names = []
    for k, p in enumerate(parts):
        name = f"assets-{k:05d}-of-{len(parts):05d}.parquet"
        os.replace(p, folder / name)
        names.append(f"assets/{name}")
    return names, rows

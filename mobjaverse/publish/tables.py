"""The published clip table: ``data/<split>-NNNNN-of-MMMMM.parquet`` per split, plus ``meta/info.json``.

Rows are the curated clip table's, unchanged but for ``source_path``, which is made relative to the
sources' common folder (a published file names no path of the machine that built it). Arrays stay raw
little-endian float32 blobs (the fast default, see docs/dataset.md); with ``lists`` every motion array is
also written as a typed nested list column ``<name>_list`` in the array's own shape (``rotations_list``:
``list<list<fixed_size_list<float32, 4>>>``, frames x joints x 4), which SQL engines, polars, ``datasets``
and the Hub's viewer read without decoding bytes. A ``preview`` column holds each clip's contact sheet as PNG
bytes (a Hugging Face ``Image``), null where the curated folder rendered none. The Arrow schema's
``huggingface`` metadata records the features the way ``datasets`` records them, so ``with_format("numpy")``
gives float32 arrays of those shapes.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mobjaverse_schemas import CLIP_SCHEMA, SCHEMA_VERSION, layout

from ..records import ARRAY_COLUMNS
from ..shards import ShardReader

#: Array columns that also get a typed nested-list copy with ``lists``: column -> the array's shape, where "T"
#: and "J" are the row's ``num_frames`` and ``num_joints`` and an integer is a fixed inner size.
LIST_COLUMNS: dict[str, tuple] = {
    "rest_positions": ("J", 3),
    "rest_rotations": ("J", 4),
    "rotations": ("T", "J", 4),
    "offsets": ("T", "J", 3),
    "joint_skin_weight": ("J",),
}
#: The image column: each clip's contact sheet (PNG bytes), as the Hub's ``Image`` feature stores it.
PREVIEW_COLUMN = "preview"
PREVIEW_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
#: A contact sheet larger than this is left out of the table (the column stays null for that clip).
MAX_PREVIEW_BYTES = 8 << 20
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


def list_type(dims: tuple) -> pa.DataType:
    """The Arrow type of an array of shape ``dims`` as nested lists (a fixed-size list for an integer size)."""
    t: pa.DataType = pa.float32()
    variable = dims
    if isinstance(dims[-1], int):
        t, variable = pa.list_(t, dims[-1]), dims[:-1]
    for _ in variable:
        t = pa.list_(t)
    return t


def list_schema(schema: pa.Schema) -> pa.Schema:
    """``schema`` with a ``<name>_list`` column after each array column of :data:`LIST_COLUMNS`."""
    fields = []
    for f in schema:
        fields.append(f)
        if f.name in LIST_COLUMNS:
            dims = ARRAY_COLUMNS[f.name][1]
            doc = f"{f.name} as nested lists of shape ({', '.join(dims)})"
            fields.append(
                pa.field(f"{f.name}_list", list_type(LIST_COLUMNS[f.name]), nullable=f.nullable, metadata={"doc": doc})
            )
    return pa.schema(fields, metadata=schema.metadata)


def published_schema(schema: pa.Schema, lists: bool) -> pa.Schema:
    """The published clip table's schema: the curated one, the list columns with ``lists``, the ``preview`` image
    column, and the ``huggingface`` features metadata."""
    out = list_schema(schema) if lists else schema
    doc = "the clip's contact sheet (PNG), null where none was rendered"
    out = out.append(pa.field(PREVIEW_COLUMN, PREVIEW_TYPE, nullable=True, metadata={"doc": doc}))
    meta = dict(out.metadata or {})
    meta[b"huggingface"] = json.dumps({"info": {"features": hf_features(out)}}).encode()
    return out.with_metadata(meta)


_HF_VALUES = {
    pa.string(): "string",
    pa.large_string(): "large_string",
    pa.binary(): "binary",
    pa.large_binary(): "large_binary",
    pa.bool_(): "bool",
    pa.int8(): "int8",
    pa.int16(): "int16",
    pa.int32(): "int32",
    pa.int64(): "int64",
    pa.uint8(): "uint8",
    pa.uint16(): "uint16",
    pa.uint32(): "uint32",
    pa.uint64(): "uint64",
    pa.float16(): "float16",
    pa.float32(): "float32",
    pa.float64(): "float64",
}


def _hf_feature(t: pa.DataType) -> dict:
    if pa.types.is_fixed_size_list(t):
        return {"feature": _hf_feature(t.value_type), "length": t.list_size, "_type": "Sequence"}
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        return {"feature": _hf_feature(t.value_type), "_type": "Sequence"}
    if pa.types.is_struct(t):
        return {t.field(i).name: _hf_feature(t.field(i).type) for i in range(t.num_fields)}
    if t not in _HF_VALUES:
        raise TypeError(f"no Hugging Face feature for the Arrow type {t}")
    return {"dtype": _HF_VALUES[t], "_type": "Value"}


def hf_features(schema: pa.Schema) -> dict:
    """Every column's ``datasets`` feature, as ``datasets`` writes it in ``huggingface`` schema metadata (nested
    lists as ``Sequence`` with the fixed inner ``length``; the preview column as ``Image``)."""
    return {f.name: {"_type": "Image"} if f.name == PREVIEW_COLUMN else _hf_feature(f.type) for f in schema}


def _blob_column(arr: pa.Array) -> pa.Array:
    if isinstance(arr, pa.ChunkedArray):
        arr = pa.concat_arrays(arr.chunks) if arr.num_chunks != 1 else arr.chunks[0]
    return arr.cast(pa.binary())


def _as_lists(arr: pa.Array, dims: tuple, frames: np.ndarray, joints: np.ndarray) -> pa.Array:
    """A binary column of float32 blobs to nested lists of shape ``dims`` per row (see :data:`LIST_COLUMNS`).

    Args:
        arr: the blob column, one array per row.
        dims: the array's shape, "T" and "J" standing for the row's ``frames`` and ``joints``.
        frames, joints: ``(N,)`` the rows' ``num_frames`` and ``num_joints``.

    Raises:
        ValueError: a blob's size is not the one its shape says.
    """
    arr = _blob_column(arr)
    n = len(arr)
    valid = ~np.asarray(arr.is_null().to_numpy(zero_copy_only=False), bool) if arr.null_count else np.ones(n, bool)
    sizes = {"T": np.where(valid, frames, 0).astype(np.int64), "J": np.where(valid, joints, 0).astype(np.int64)}
    shape = [sizes[d] if isinstance(d, str) else np.full(n, d, np.int64) for d in dims]
    offs = np.frombuffer(arr.buffers()[1], np.int32, count=n + 1, offset=arr.offset * 4).astype(np.int64)
    if np.any(np.diff(offs) != 4 * np.prod(shape, axis=0)):
        bad = int(np.flatnonzero(np.diff(offs) != 4 * np.prod(shape, axis=0))[0])
        raise ValueError(f"row {bad}: the array blob does not hold ({', '.join(map(str, dims))}) float32 values")
    lo, hi = int(offs[0]), int(offs[-1])
    data = arr.buffers()[2]
    flat = np.frombuffer(data, dtype="<f4", count=(hi - lo) // 4, offset=lo) if hi > lo else np.zeros(0, "<f4")
    values: pa.Array = pa.array(flat, type=pa.float32())
    variable = list(range(len(dims)))
    if isinstance(dims[-1], int):
        values = pa.FixedSizeListArray.from_arrays(values, dims[-1])
        variable = variable[:-1]
    # innermost variable level first: level l holds one list per (row, index of every outer level), each of the
    # row's size along l
    for level in reversed(variable):
        repeat = np.prod(shape[:level], axis=0) if level else np.ones(n, np.int64)
        lengths = np.repeat(shape[level], repeat)
        offsets = pa.array(np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32))
        mask = pa.array(~valid) if level == 0 and arr.null_count else None
        values = pa.ListArray.from_arrays(offsets, values, mask=mask)
    return values


def _previews(meta_json: list, curated: Path | None) -> pa.Array:
    """Each clip's contact sheet (``renders/<clip>/contact_sheet.png``, named by ``meta["preview"]``) as image
    structs; null where there is none, it is larger than :data:`MAX_PREVIEW_BYTES` or it lies outside ``curated``."""
    out = []
    root = curated.resolve() if curated is not None else None
    for m in meta_json:
        item = None
        try:
            rel = json.loads(m).get("preview") if m and root is not None else None
        except (ValueError, AttributeError):
            rel = None
        if isinstance(rel, str) and rel:
            sheet = (root / rel / "contact_sheet.png").resolve()
            if sheet.is_relative_to(root) and sheet.is_file() and sheet.stat().st_size <= MAX_PREVIEW_BYTES:
                item = {"bytes": sheet.read_bytes(), "path": f"{Path(rel).name}.png"}
        out.append(item)
    return pa.array(out, PREVIEW_TYPE)


def _rewrite(batch: pa.RecordBatch, root: str, lists: bool, schema: pa.Schema, curated: Path | None) -> pa.RecordBatch:
    cols: dict[str, pa.Array] = {}
    for name in batch.schema.names:
        cols[name] = batch.column(name)
    cols["source_path"] = pa.array([relative_source(p, root) for p in cols["source_path"].to_pylist()], pa.string())
    if lists:
        frames = np.asarray(cols["num_frames"].to_numpy(zero_copy_only=False), np.int64)
        joints = np.asarray(cols["num_joints"].to_numpy(zero_copy_only=False), np.int64)
        for name, dims in LIST_COLUMNS.items():
            cols[f"{name}_list"] = _as_lists(cols[name], dims, frames, joints)
    cols[PREVIEW_COLUMN] = _previews(cols["meta_json"].to_pylist(), curated)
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
    curated: Path | None = None,
) -> pa.Schema:
    """Stream the clip table into ``out/data/<split>-NNNNN-of-MMMMM.parquet``; fills ``stats[split].files``.

    ``curated`` is the curated folder whose rendered contact sheets fill the ``preview`` column.
    """
    schema = published_schema(CLIP_SCHEMA, lists)
    data = layout.data_dir(out)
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
                    part = _rewrite(batch.take(pa.array(take, pa.int32())), root, lists, schema, curated)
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
            entry.update(
                encoding="nested lists, one level per dimension (the innermost of fixed size)",
                dtype=dtype,
                shape=[int(d) if d.isdigit() else d for d in dims],
                shape_formula="(" + ", ".join(dims) + ("," if len(dims) == 1 else "") + ")",
            )
        elif f.name == PREVIEW_COLUMN:
            entry.update(encoding="PNG bytes in a {bytes, path} struct (the Hugging Face Image feature)")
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
    folder = layout.table_dir(out, layout.ASSETS)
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

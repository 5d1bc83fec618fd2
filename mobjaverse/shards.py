"""Parquet shard IO: an atomic, size-rotating writer and an indexed reader over a folder of shards.

Layout of a dataset folder: ``<dir>/<table>/<prefix>-<NNNNN>.parquet`` (for example ``clips/part-00000.parquet``).
Files are written as ``.<name>.tmp`` and renamed on close, so a reader never sees half a file; files whose
names start with ``.`` are ignored by the reader.
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from schemas import SCHEMAS

from . import records

log = logging.getLogger(__name__)


class ShardWriter:
    """Write rows of one table as Parquet shards with the table's explicit schema.

    Args:
        root: dataset folder; shards go to ``root/<table>/``.
        table: ``clips``, ``assets``, ``decisions`` or ``failures`` (see :mod:`schemas`).
        prefix: file-name prefix, so that parallel tasks write disjoint files (``task-00003``).
        max_file_bytes: a shard is closed and a new one started past this size.
        row_group_bytes: target uncompressed size of a row group. Small groups make random access
            cheap (a read decodes one group); the reader's cache makes full scans indifferent to it.
        max_row_group_rows: cap on rows per group.
        compression: Parquet codec (``zstd``, ``lz4``, ``snappy``, ``none``).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        table: str = "clips",
        prefix: str = "part",
        max_file_bytes: int = 512 << 20,
        row_group_bytes: int = 4 << 20,
        max_row_group_rows: int = 64,
        compression: str = "zstd",
        compression_level: int | None = 1,
    ):
        if table not in SCHEMAS:
            raise ValueError(f"unknown table {table!r}; expected one of {sorted(SCHEMAS)}")
        self.schema = SCHEMAS[table]
        self.dir = Path(root) / table
        self.dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.max_file_bytes = max_file_bytes
        self.row_group_bytes = row_group_bytes
        self.max_row_group_rows = max_row_group_rows
        self.compression = compression
        self.compression_level = compression_level if compression in ("zstd", "gzip", "brotli") else None
        self._rows: list[dict[str, Any]] = []
        self._row_bytes = 0
        self._writer: pq.ParquetWriter | None = None
        self._tmp: Path | None = None
        self._index = 0
        self.files: list[Path] = []
        self.rows_written = 0

    def _open(self) -> None:
        name = f"{self.prefix}-{self._index:05d}.parquet"
        self._final = self.dir / name
        self._tmp = self.dir / f".{name}.tmp"
        self._sink = pa.OSFile(str(self._tmp), "wb")
        self._writer = pq.ParquetWriter(
            self._sink, self.schema, compression=self.compression, compression_level=self.compression_level,
            write_statistics=["clip_id", "asset_id", "item_id"], use_dictionary=["source_format", "stage", "reason",
                                                                                  "split", "category"],
        )  # fmt: skip
        self._index += 1

    def write(self, row: dict[str, Any]) -> None:
        """Buffer one row (as :func:`mobjaverse.records.clip_to_row` returns)."""
        self._rows.append(row)
        self._row_bytes += sum(len(v) for v in row.values() if isinstance(v, bytes | bytearray))
        if self._row_bytes >= self.row_group_bytes or len(self._rows) >= self.max_row_group_rows:
            self._flush()

    def write_many(self, rows: Iterable[dict[str, Any]]) -> None:
        for r in rows:
            self.write(r)

    def _flush(self) -> None:
        if not self._rows:
            return
        if self._writer is None:
            self._open()
        table = pa.Table.from_pylist(self._rows, schema=self.schema)
        self._writer.write_table(table, row_group_size=len(self._rows))
        self.rows_written += len(self._rows)
        self._rows, self._row_bytes = [], 0
        if self._sink.tell() >= self.max_file_bytes:
            self._close_file()

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._writer.close()
        self._sink.close()
        os.replace(self._tmp, self._final)
        self.files.append(self._final)
        self._writer = None

    def close(self) -> list[Path]:
        """Flush, close and rename the current shard; returns every shard written."""
        self._flush()
        self._close_file()
        return self.files

    def abort(self) -> None:
        """Drop the shard being written (its temporary file is removed)."""
        if self._writer is not None:
            self._writer.close()
            self._sink.close()
            self._tmp.unlink(missing_ok=True)
            self._writer = None
        self._rows = []

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def shard_files(root: str | os.PathLike, table: str = "clips") -> list[Path]:
    """The finished shards of ``table`` under ``root`` (or in ``root`` itself when it holds them), sorted."""
    root = Path(root)
    d = root / table if (root / table).is_dir() else root
    return sorted(p for p in d.glob("*.parquet") if not p.name.startswith("."))


class ShardReader:
    """Random and sequential access to a folder of shards.

    Position ``i`` and ``clip_id`` lookups are O(1) after an index built at open (row-group row counts
    from the Parquet footers; ids read from one column). Decoded row groups are kept in a small LRU
    cache, so reading neighbours or scanning costs one decode per group. Rows come back as dicts whose
    binary columns are numpy views of Arrow's buffers (no copies).

    Args:
        root: dataset folder (or a folder of ``.parquet`` files).
        table: which table.
        columns: columns to read (default all); fewer columns read faster.
        cache_groups: how many decoded row groups to keep.
    """

    def __init__(self, root: str | os.PathLike, table: str = "clips", columns: list[str] | None = None,
                 cache_groups: int = 8):  # fmt: skip
        self.files = shard_files(root, table)
        self.table = table
        self.columns = columns
        self.cache_groups = cache_groups
        self._pf: dict[int, pq.ParquetFile] = {}
        self._cache: OrderedDict[tuple[int, int], pa.Table] = OrderedDict()
        counts, file_of, group_of, start_of = [], [], [], []
        for fi, f in enumerate(self.files):
            md = pq.ParquetFile(f).metadata
            for g in range(md.num_row_groups):
                n = md.row_group(g).num_rows
                counts.append(n)
                file_of.append(fi)
                group_of.append(g)
        counts = np.asarray(counts, dtype=np.int64)
        self._group_file = np.asarray(file_of, dtype=np.int32)
        self._group_index = np.asarray(group_of, dtype=np.int32)
        self._group_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        n = int(self._group_start[-1])
        # Position -> row group, as a flat array: O(1) per lookup, 4 bytes per row.
        self._pos_group = np.repeat(np.arange(len(counts), dtype=np.int32), counts) if n else np.zeros(0, np.int32)
        self._ids: dict[str, int] | None = None

    def __len__(self) -> int:
        return int(self._group_start[-1])

    def _file(self, fi: int) -> pq.ParquetFile:
        pf = self._pf.get(fi)
        if pf is None:
            pf = self._pf[fi] = pq.ParquetFile(self.files[fi], memory_map=True)
        return pf

    def _group(self, g: int) -> pa.Table:
        key = (int(self._group_file[g]), int(self._group_index[g]))
        t = self._cache.get(key)
        if t is not None:
            self._cache.move_to_end(key)
            return t
        t = self._file(key[0]).read_row_group(key[1], columns=self.columns, use_threads=False)
        self._cache[key] = t
        if len(self._cache) > self.cache_groups:
            self._cache.popitem(last=False)
        return t

    def _id_column(self) -> str:
        return {"clips": "clip_id", "assets": "asset_id", "decisions": "item_id", "failures": "source_path"}[self.table]

    @property
    def ids(self) -> dict[str, int]:
        """Map from id (``clip_id`` for clips) to position, built on first use."""
        if self._ids is None:
            col = self._id_column()
            ids: dict[str, int] = {}
            for f in self.files:
                for v in pq.read_table(f, columns=[col]).column(col).to_pylist():
                    ids[v] = len(ids)
            self._ids = ids
        return self._ids

    def row(self, i: int) -> dict[str, Any]:
        """Row ``i`` with its binary columns decoded to shaped numpy views."""
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"position {i} out of range for {n} rows")
        g = int(self._pos_group[i])
        t = self._group(g)
        k = i - int(self._group_start[g])
        return records.decode(_table_row(t, k))

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.row(i)

    def get(self, key: str) -> dict[str, Any]:
        """Row by id; KeyError naming the id when absent."""
        try:
            return self.row(self.ids[key])
        except KeyError:
            raise KeyError(f"{key!r} not in {self.table} under {self.files[0].parent if self.files else '?'}") from None

    def clip(self, i: int | str):
        """The :class:`mobjaverse.data.Clip` at position or id ``i``."""
        return records.row_to_clip(self.get(i) if isinstance(i, str) else self.row(i))

    def asset(self, i: int | str):
        """The :class:`mobjaverse.data.Asset` at position or id ``i``."""
        return records.row_to_asset(self.get(i) if isinstance(i, str) else self.row(i))

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for batch in self.iter_batches():
            for k in range(batch.num_rows):
                yield records.decode(_table_row(batch, k))

    def iter_batches(self, columns: list[str] | None = None) -> Iterator[pa.RecordBatch]:
        """Stream every row group of every shard in order (bounded memory)."""
        cols = columns or self.columns
        for f in self.files:
            pf = pq.ParquetFile(f, memory_map=True)
            for g in range(pf.metadata.num_row_groups):
                yield from pf.read_row_group(g, columns=cols, use_threads=False).to_batches()

    def read_column(self, column: str) -> pa.ChunkedArray:
        """One column over all shards (for statistics and splits)."""
        parts = [pq.read_table(f, columns=[column]).column(column) for f in self.files]
        return pa.chunked_array([c for p in parts for c in p.chunks], type=SCHEMAS[self.table].field(column).type)

    def __getstate__(self):
        # Parquet handles and cached tables do not cross process boundaries (DataLoader workers).
        state = dict(self.__dict__)
        state["_pf"] = {}
        state["_cache"] = OrderedDict()
        return state


def _binary_view(arr: pa.Array, k: int) -> memoryview | None:
    """Zero-copy view of element ``k`` of a binary array."""
    if arr.null_count and not arr[k].is_valid:
        return None
    offsets = np.frombuffer(arr.buffers()[1], dtype=np.int32, count=len(arr) + 1, offset=arr.offset * 4)
    data = arr.buffers()[2]
    start, end = int(offsets[k]), int(offsets[k + 1])
    return memoryview(data)[start:end]


def _table_row(t: pa.Table | pa.RecordBatch, k: int) -> dict[str, Any]:
    """Row ``k`` of a table as a dict; binary columns as zero-copy memoryviews."""
    out: dict[str, Any] = {}
    for name in t.column_names:
        col = t.column(name)
        if isinstance(col, pa.ChunkedArray):
            arr, kk = _locate(col, k)
        else:
            arr, kk = col, k
        if pa.types.is_binary(arr.type):
            out[name] = _binary_view(arr, kk)
        else:
            out[name] = arr[kk].as_py()
    return out


def _locate(col: pa.ChunkedArray, k: int) -> tuple[pa.Array, int]:
    for chunk in col.chunks:
        if k < len(chunk):
            return chunk, k
        k -= len(chunk)
    raise IndexError(k)


def write_table(root: str | os.PathLike, table: str, rows: Iterable[dict[str, Any]], **kw) -> list[Path]:
    """Write ``rows`` as shards of ``table`` under ``root`` and return the files."""
    with ShardWriter(root, table, **kw) as w:
        w.write_many(rows)
    return w.files

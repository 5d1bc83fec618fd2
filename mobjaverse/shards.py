"""Parquet shard IO: an atomic, size-rotating writer and an indexed reader over a folder of shards.

Layout of a dataset folder: ``<dir>/<table>/<prefix>-<NNNNN>.parquet`` (for example ``clips/part-00000.parquet``).
Files are written under a temporary name unique to the attempt (``.<name>.<pid>-<random>.tmp``), synced
and renamed on close, so a reader never sees half a file; files whose
names start with ``.`` are ignored by the reader.

Parquet is the storage and exchange format (compressed, self-describing, readable by any Arrow tool). For
training, random access to single clips matters more: decoding a Parquet row group costs about 0.5 to 1 ms
even with one clip in it. :func:`materialize` therefore converts the shards once into uncompressed Arrow IPC
files that :class:`ShardReader` memory-maps (``cache_dir=``), which serves a random clip in microseconds
without copies. docs/dataset.md gives the measurements behind this (``benchmarks/bench_shards.py``).
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mobjaverse_schemas import SCHEMAS

from . import records, storage
from .arrow_rows import ArrowRow, arrow_runs
from .shard_cache import CACHE_BATCH_BYTES, default_cache_dir, materialize  # noqa: F401 (re-exported)
from .shard_files import ShardError, named, shard_files  # noqa: F401 (re-exported)
from .tasks.atomic import commit, tmp_name

log = logging.getLogger(__name__)


def open_shard(path: str | os.PathLike, memory_map: bool = True) -> pq.ParquetFile:
    """A shard opened for reading with its page checksums verified (a damaged page raises, never decodes).

    ``memory_map=False`` reads with ``pread`` instead: the pages a long-lived reader touches stay in the page
    cache, not in its own resident memory (a driver that reads clips all over a large table).
    """
    with named(path):
        return pq.ParquetFile(path, memory_map=memory_map, page_checksum_verification=True)


@contextmanager
def system_memory_pool():
    """Arrow allocations made in the block come from the C library's allocator (``pa.system_memory_pool()``).

    For a long-lived process that reads a large table once, a piece at a time (a pipeline driver planning a
    stage): pyarrow's default pool (mimalloc) keeps memory the reads freed in proportion to what was read, the
    C allocator reuses it, so the process's peak stays that of one piece. Buffers remember their pool, so
    freeing them after the block is safe. The pool is process-wide while the block runs.
    """
    previous = pa.default_memory_pool()
    pa.set_memory_pool(pa.system_memory_pool())
    try:
        yield
    finally:
        pa.set_memory_pool(previous)


class ShardWriter:
    """Write rows of one table as Parquet shards with the table's explicit schema.

    Args:
        root: dataset folder; shards go to ``root/<table>/``.
        table: ``clips``, ``assets``, ``decisions`` or ``failures`` (see :mod:`mobjaverse_schemas`).
        prefix: file-name prefix, so that parallel tasks write disjoint files (``task-00003``).
        max_file_bytes: a shard is closed and a new one started past this size.
        row_group_bytes: target uncompressed size of a row group. Random access goes through the reader's
            memory-mapped cache, so groups are sized for compression and scans, not for single-row reads.
        max_row_group_rows: cap on rows per group.
        compression: Parquet codec (``lz4``, ``zstd``, ``snappy``, ``none``). LZ4 is the default: on motion
            data it files about 10% larger than zstd level 1 but a full scan decodes it 2.5 times as fast
            (docs/dataset.md); use ``zstd`` for archives.
        compression_level: codec level where the codec has one (zstd, gzip, brotli).
        durable: ``fsync`` each shard and its folder before it gets its final name (the default). False
            only renames it: whole for every process, lost in a machine crash; for tables that can be made
            again from an input that is kept (a curation run's first intermediate table).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        table: str = "clips",
        prefix: str = "part",
        max_file_bytes: int = 512 << 20,
        row_group_bytes: int = 4 << 20,
        max_row_group_rows: int = 64,
        compression: str = "lz4",
        compression_level: int | None = None,
        durable: bool = True,
    ):
        if table not in SCHEMAS:
            raise ValueError(f"unknown table {table!r}; expected one of {sorted(SCHEMAS)}")
        self.schema = SCHEMAS[table]
        self.table = table
        self._names = set(self.schema.names)
        self._required = [f.name for f in self.schema if not f.nullable]
        self.dir = Path(root) / table
        self.dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.max_file_bytes = max_file_bytes
        self.row_group_bytes = row_group_bytes
        self.max_row_group_rows = max_row_group_rows
        self.compression = compression
        self.compression_level = compression_level if compression in ("zstd", "gzip", "brotli") else None
        self.durable = durable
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
        self._tmp = tmp_name(self._final)  # unique per attempt: overlapping runs never share a temp file
        self._sink = pa.OSFile(str(self._tmp), "wb")
        self._writer = pq.ParquetWriter(
            self._sink,
            self.schema,
            compression=self.compression,
            compression_level=self.compression_level,
            write_statistics=["clip_id", "asset_id", "item_id"],
            use_dictionary=["source_format", "stage", "reason", "split", "category"],
            write_page_checksum=True,  # CRC32 per page: readers verify them, so a damaged page is never decoded
        )
        self._index += 1

    def write(self, row: dict[str, Any]) -> None:
        """Buffer one row (as :func:`mobjaverse.records.clip_to_row` returns, or an :class:`ArrowRow` passed through).

        Raises:
            ValueError: a column the schema does not know, or a missing value for a non-nullable column.
        """
        if isinstance(row, ArrowRow):  # a row of a table of this schema, written as it is (no re-encoding)
            self._rows.append(row)
            self._row_bytes += row.nbytes
            if self._row_bytes >= self.row_group_bytes or len(self._rows) >= self.max_row_group_rows:
                self._flush()
            return
        unknown = row.keys() - self._names
        if unknown:
            raise ValueError(f"{self.dir}: columns {sorted(unknown)} are not in the {self.table!r} schema")
        missing = [c for c in self._required if row.get(c) is None]
        if missing:
            raise ValueError(f"{self.dir}: row lacks non-nullable columns {missing}")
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
        table = self._table(self._rows)
        self._writer.write_table(table, row_group_size=len(self._rows))
        self.rows_written += len(self._rows)
        self._rows, self._row_bytes = [], 0
        if self._sink.tell() >= self.max_file_bytes:
            self._close_file()

    def _table(self, rows: list) -> pa.Table:
        """The buffered rows as one table: runs of row dicts converted, passed-through rows sliced, in order."""
        if not any(isinstance(r, ArrowRow) for r in rows):
            return pa.Table.from_pylist(rows, schema=self.schema)
        parts: list[pa.Table] = []
        run: list[dict[str, Any]] = []
        for r in arrow_runs(rows):
            if isinstance(r, pa.Table):
                if run:
                    parts.append(pa.Table.from_pylist(run, schema=self.schema))
                    run = []
                parts.append(r if r.schema.equals(self.schema) else r.cast(self.schema))
            else:
                run.append(r)
        if run:
            parts.append(pa.Table.from_pylist(run, schema=self.schema))
        if len(parts) == 1 and all(c.num_chunks == 1 for c in parts[0].columns):
            return parts[0]  # one slice of one input table: written without a copy
        # one chunk per column, as from_pylist makes it: the writer splits pages at chunk boundaries, and the
        # same rows must give the same bytes whichever way they arrived (a copy of the group, ~0.1 ms per MB)
        return pa.concat_tables(parts).combine_chunks()

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._writer.close()
        self._sink.close()
        # fsync, rename, fsync the folder: durable before any marker names it (durable=False: renamed only, for
        # a table that can be made again from a kept input; its marker says so: mobjaverse.tasks.markers)
        commit(self._tmp, self._final, self.durable)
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


# ---------------------------------------------------------------------------------------------------------------
# Row extraction from one record batch without per-value Arrow scalars.

_BIN, _STR, _NUMLIST, _NUM, _OTHER = range(5)


class _Columns:
    """O(1) row access into one batch: numpy views of the Arrow buffers, built once per batch."""

    def __init__(self, batch: pa.Table | pa.RecordBatch):
        self.num_rows = batch.num_rows
        self.cols: list[tuple] = []
        for name in batch.column_names:
            arr = batch.column(name)
            if isinstance(arr, pa.ChunkedArray):
                arr = arr.chunks[0] if arr.num_chunks == 1 else pa.concat_arrays(arr.chunks)
            nulls = arr.is_null().to_numpy(zero_copy_only=False) if arr.null_count else None
            typ = arr.type
            if pa.types.is_binary(typ) or pa.types.is_string(typ):
                offsets = _offsets(arr)
                data = arr.buffers()[2]
                # read-only: rows share the decoded group with every other reader of it
                mv = memoryview(data).toreadonly() if data is not None else memoryview(b"")
                self.cols.append((name, _BIN if pa.types.is_binary(typ) else _STR, offsets, mv, nulls))
            elif pa.types.is_list(typ) and (
                pa.types.is_integer(typ.value_type) or pa.types.is_floating(typ.value_type)
            ):
                offsets = _offsets(arr)
                values = arr.values.to_numpy(zero_copy_only=arr.values.null_count == 0)
                values.flags.writeable = False
                self.cols.append((name, _NUMLIST, offsets, values, nulls))
            elif pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ):
                self.cols.append((name, _NUM, arr.to_numpy(zero_copy_only=False), None, nulls))
            else:
                self.cols.append((name, _OTHER, arr, None, nulls))

    def row(self, k: int) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, kind, a, b, nulls in self.cols:
            if nulls is not None and nulls[k]:
                out[name] = None
            elif kind == _BIN:
                out[name] = b[a[k] : a[k + 1]]
            elif kind == _STR:
                out[name] = str(b[a[k] : a[k + 1]], "utf-8")
            elif kind == _NUMLIST:
                out[name] = b[a[k] : a[k + 1]]
            elif kind == _NUM:
                out[name] = a[k].item()
            else:
                out[name] = a[k].as_py()
        return out


#: records.ARRAY_COLUMNS compiled once: column -> (little-endian dtype, dims as ints or scalar column names).
_PLAN = {
    c: (np.dtype(dt).newbyteorder("<"), tuple(int(d) if d.isdigit() else d for d in dims))
    for c, (dt, dims) in records.ARRAY_COLUMNS.items()
}


def _decode(row: dict[str, Any]) -> dict[str, Any]:
    """:func:`mobjaverse.records.decode` in place, for rows fresh from :class:`_Columns` (the hot path)."""
    for col, (dtype, dims) in _PLAN.items():
        v = row.get(col)
        if v is not None and not isinstance(v, np.ndarray):
            shape = tuple(d if type(d) is int else int(row[d]) for d in dims)
            row[col] = np.frombuffer(v, dtype=dtype).reshape(shape)
    return row


def _offsets(arr: pa.Array) -> np.ndarray:
    """The ``len + 1`` value offsets of a binary, string or list array (a view, shifted to the data buffer)."""
    return np.frombuffer(arr.buffers()[1], dtype=np.int32, count=len(arr) + 1, offset=arr.offset * 4)


# ---------------------------------------------------------------------------------------------------------------


class ShardReader:
    """Random and sequential access to a folder of shards.

    Position ``i`` and id lookups are O(1) after an index built at open (row counts from the Parquet
    footers or the IPC cache; ids read from one column on first use). Rows come back as dicts whose
    binary columns are shaped numpy arrays viewing Arrow's buffers and whose numeric list columns
    (``parents``) are numpy views, so nothing is copied.

    Two backings, chosen by ``cache_dir``:

    * ``None``: Parquet row groups are decoded on demand and the last ``cache_groups`` kept (an LRU),
      so scans and neighbours cost one decode per group, but a random row costs a whole group's decode.
    * a folder (or ``"auto"``, :func:`default_cache_dir`): every shard is converted once to an
      uncompressed Arrow IPC file (:func:`materialize`) that is memory-mapped; a random row then costs
      a few microseconds and the page cache is shared by every process reading it (DataLoader workers).

    The reader pickles without open files or decoded data, so each DataLoader worker opens its own.

    Args:
        root: dataset folder (or a folder of ``.parquet`` files), or its URL (``s3://``, ``gs://``, ``hf://``,
            ``memory://``, ``file://``): remote shards are converted once into the local cache (``cache_dir``
            ``"auto"`` when None: a private per-user folder) and served from it.
        table: which table.
        columns: columns to return (default all); fewer columns read faster.
        cache_groups: how many decoded Parquet row groups to keep.
        cache_dir: the memory-mapped IPC cache folder, ``"auto"``, or None for plain Parquet.
        memory_map: memory-map the Parquet shards (the default). A reader kept open while it reads rows from
            all over a large table holds every page it touched as its own resident memory while mapped; False
            reads them with ``pread`` (``cache_dir=None`` only), so its memory is the decoded groups alone.
        open_files: keep at most this many Parquet shards open (the most recently read), or None for all. An
            open shard holds its footer, a few MB for a 5,000-clip shard (the statistics of its binary columns),
            so a reader over a table of many shards that must stay small bounds them.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        table: str = "clips",
        columns: list[str] | None = None,
        cache_groups: int = 8,
        cache_dir: str | os.PathLike | None = None,
        memory_map: bool = True,
        open_files: int | None = None,
    ):
        if table not in SCHEMAS:
            raise ValueError(f"unknown table {table!r}; expected one of {sorted(SCHEMAS)}")
        root = storage.normalise(root)
        if isinstance(root, str) and cache_dir is None:
            cache_dir = "auto"  # remote shards are read through the local memory-mapped cache
        if not isinstance(root, str) and not os.path.exists(root):
            raise FileNotFoundError(f"{root}: no such dataset folder")
        self.root = root
        self.table = table
        self.files = shard_files(root, table)
        self.columns = list(columns) if columns is not None else None
        if self.columns is not None:
            unknown = [c for c in self.columns if c not in SCHEMAS[table].names]
            if unknown:
                raise ValueError(f"unknown columns {unknown} for table {table!r}")
        self.cache_groups = cache_groups
        self.memory_map = memory_map
        self.open_files = open_files
        if cache_dir == "auto":
            cache_dir = default_cache_dir(root)
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.cache_files = materialize(root, table, self.cache_dir) if self.cache_dir is not None else None
        counts, file_of, part_of = [], [], []
        if self.cache_files is None:
            for fi, f in enumerate(self.files):
                md = open_shard(f).metadata
                for g in range(md.num_row_groups):
                    counts.append(md.row_group(g).num_rows)
                    file_of.append(fi)
                    part_of.append(g)
        else:
            for fi, f in enumerate(self.cache_files):
                with pa.memory_map(str(f)) as src:
                    r = pa.ipc.open_file(src)
                    for b in range(r.num_record_batches):
                        counts.append(r.get_batch(b).num_rows)
                        file_of.append(fi)
                        part_of.append(b)
        counts = np.asarray(counts, dtype=np.int64)
        self._part_file = np.asarray(file_of, dtype=np.int32)
        self._part_index = np.asarray(part_of, dtype=np.int32)
        self._part_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        n = int(self._part_start[-1])
        # Position -> part, as a flat array: O(1) per lookup, 4 bytes per row.
        self._pos_part = np.repeat(np.arange(len(counts), dtype=np.int32), counts) if n else np.zeros(0, np.int32)
        self._ids: dict[str, int] | None = None
        self._reset()

    def _reset(self) -> None:
        self._pf: dict[int, pq.ParquetFile] = {}
        self._ipc: dict[int, pa.ipc.RecordBatchFileReader] = {}
        self._lru: OrderedDict[int, _Columns] = OrderedDict()
        self._views: dict[int, _Columns] = {}

    def __len__(self) -> int:
        return int(self._part_start[-1])

    @property
    def memory_mapped(self) -> bool:
        """True when rows are served from the memory-mapped IPC cache."""
        return self.cache_files is not None

    def _parquet(self, fi: int) -> pq.ParquetFile:
        pf = self._pf.pop(fi, None)
        if pf is None:
            pf = open_shard(self.files[fi], self.memory_map)
        self._pf[fi] = pf  # the most recent last
        if self.open_files is not None and len(self._pf) > self.open_files:
            del self._pf[next(iter(self._pf))]
        return pf

    def _ipc_file(self, fi: int) -> pa.ipc.RecordBatchFileReader:
        r = self._ipc.get(fi)
        if r is None:
            r = self._ipc[fi] = pa.ipc.open_file(pa.memory_map(str(self.cache_files[fi])))
        return r

    def _read_part(self, p: int, columns: list[str] | None) -> pa.Table | pa.RecordBatch:
        fi, k = int(self._part_file[p]), int(self._part_index[p])
        if self.cache_files is None:
            with named(self.files[fi]):
                return self._parquet(fi).read_row_group(k, columns=columns, use_threads=False)
        b = self._ipc_file(fi).get_batch(k)
        return b.select(columns) if columns is not None else b

    def _columns_of(self, p: int) -> _Columns:
        if self.cache_files is not None:  # views of a memory map: cheap to keep them all
            c = self._views.get(p)
            if c is None:
                c = self._views[p] = _Columns(self._read_part(p, self.columns))
            return c
        c = self._lru.get(p)
        if c is not None:
            self._lru.move_to_end(p)
            return c
        c = self._lru[p] = _Columns(self._read_part(p, self.columns))
        if len(self._lru) > self.cache_groups:
            self._lru.popitem(last=False)
        return c

    def _id_column(self) -> str:
        ids = {"clips": "clip_id", "assets": "asset_id", "decisions": "item_id", "failures": "source_path"}
        return ids[self.table]

    @property
    def ids(self) -> dict[str, int]:
        """Map from id (``clip_id`` for clips) to position, built on first use."""
        if self._ids is None:
            ids: dict[str, int] = {}
            for v in self.read_column(self._id_column()).to_pylist():
                ids.setdefault(v, len(ids))
            if len(ids) != len(self):
                log.warning("%s: %d rows but %d distinct ids", self.root, len(self), len(ids))
                ids = {}
                for i, v in enumerate(self.read_column(self._id_column()).to_pylist()):
                    ids.setdefault(v, i)
            self._ids = ids
        return self._ids

    def raw_row(self, i: int) -> dict[str, Any]:
        """Row ``i`` as stored: binary columns as memoryviews of Arrow's buffers."""
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"position {i} out of range for {n} rows")
        p = int(self._pos_part[i])
        return self._columns_of(p).row(i - int(self._part_start[p]))

    def row(self, i: int) -> dict[str, Any]:
        """Row ``i`` with its binary columns decoded to shaped, read-only numpy views."""
        return _decode(self.raw_row(i))

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.row(i)

    def get(self, key: str) -> dict[str, Any]:
        """Row by id; KeyError naming the id when absent."""
        try:
            pos = self.ids[key]
        except KeyError:
            raise KeyError(f"{key!r} not in {self.table} under {self.root}") from None
        return self.row(pos)

    def clip(self, i: int | str):
        """The :class:`mobjaverse.data.Clip` at position or id ``i``."""
        return records.row_to_clip(self.get(i) if isinstance(i, str) else self.row(i))

    def asset(self, i: int | str):
        """The :class:`mobjaverse.data.Asset` at position or id ``i``."""
        return records.row_to_asset(self.get(i) if isinstance(i, str) else self.row(i))

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for batch in self.iter_batches():
            cols = _Columns(batch)
            for k in range(batch.num_rows):
                yield _decode(cols.row(k))

    def iter_batches(self, columns: list[str] | None = None) -> Iterator[pa.RecordBatch]:
        """Stream every row group (or cache batch) of every shard in order, with bounded memory."""
        cols = columns or self.columns
        if self.cache_files is None:
            for f in self.files:
                pf = open_shard(f)
                for g in range(pf.metadata.num_row_groups):
                    with named(f):
                        batches = pf.read_row_group(g, columns=cols, use_threads=False).to_batches()
                    yield from batches
        else:
            for f in self.cache_files:
                r = pa.ipc.open_file(pa.memory_map(str(f)))  # buffers keep the map alive, so no close here
                for b in range(r.num_record_batches):
                    batch = r.get_batch(b)
                    yield batch.select(cols) if cols is not None else batch

    def read_column(self, column: str) -> pa.ChunkedArray:
        """One column over all shards (for statistics, splits and samplers)."""
        typ = SCHEMAS[self.table].field(column).type
        if self.cache_files is None:
            parts = []
            for f in self.files:
                with named(f):
                    parts.append(open_shard(f).read(columns=[column], use_threads=False).column(column))
            return pa.chunked_array([c for p in parts for c in p.chunks], type=typ)
        chunks = [b.column(0) for b in self.iter_batches(columns=[column])]
        return pa.chunked_array(chunks, type=typ)

    def __getstate__(self):
        # Open files and views of their buffers do not cross process boundaries (DataLoader workers).
        state = dict(self.__dict__)
        for k in ("_pf", "_ipc", "_lru", "_views"):
            state.pop(k, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._reset()


def read_columns(root: str | os.PathLike, table: str, columns: list[str]) -> pa.Table:
    """A few columns of every shard of ``table`` (local or remote), without the cache (statistics, summaries)."""
    parts = []
    for f in shard_files(root, table):
        if isinstance(f, Path):
            parts.append(pq.read_table(f, columns=columns))
        else:
            parts.append(read_remote_table(f, columns))
    if not parts:
        return SCHEMAS[table].empty_table().select(columns)
    return pa.concat_tables(parts)


def read_remote_table(url: str, columns: list[str] | None = None) -> pa.Table:
    """One remote Parquet file read in the calling thread.

    An fsspec file handed to pyarrow's threaded readers (``pq.read_table``) is read from, and at last released
    by, Arrow's own threads; one that still holds it when the interpreter exits is stopped inside C++ and the
    process aborts ("terminate called without an active exception"). Reading without threads keeps every call
    into Python on this thread, and the file is closed before returning.
    """
    fs, path = storage.filesystem(url)
    with fs.open(path, "rb") as fh, pq.ParquetFile(fh, pre_buffer=False) as pf:
        return pf.read(columns=columns, use_threads=False)


def write_table(root: str | os.PathLike, table: str, rows: Iterable[dict[str, Any]], **kw) -> list[Path]:
    """Write ``rows`` as shards of ``table`` under ``root`` and return the files."""
    with ShardWriter(root, table, **kw) as w:
        w.write_many(rows)
    return w.files

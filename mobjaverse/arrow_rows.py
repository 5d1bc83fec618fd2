"""Rows of an Arrow table without copies, and rows passed through to a shard writer unchanged.

``Table.to_pylist`` copies every binary value into a Python ``bytes`` object and ``Table.from_pylist``
copies it back; at J = 64, T = 256 a clip row holds 460 KB of arrays, and the two conversions cost more
than most curation stages' maths. :func:`table_rows` instead gives each binary column of a row as a typed,
read-only numpy view of the table's own buffer (what :func:`mobjaverse.records.decode_array` would make of
the bytes, so every consumer of a row dict works unchanged), and remembers where each row came from. A
stage that keeps a row unchanged hands back :class:`ArrowRow` (its place in the input table), which
:class:`mobjaverse.shards.ShardWriter` writes without decoding or re-encoding anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from mobjaverse_schemas import array_columns

_ARRAYS = array_columns()


@dataclass(frozen=True)
class ArrowRow:
    """One row of an Arrow table, to be written as it is.

    Attributes:
        table: the table it was read from (shared by its rows, never copied).
        index: the row's position in ``table``.
        nbytes: the row's binary payload in bytes (the writer's row-group accounting counts the same bytes
            for a row dict).
    """

    table: pa.Table
    index: int
    nbytes: int

    def __reduce__(self):  # pickled (crash-isolated stages) as its own row only, not the whole table
        return (ArrowRow, (self.table.slice(self.index, 1).combine_chunks(), 0, self.nbytes))


def arrow_runs(rows: list) -> list:
    """``rows`` with each run of consecutive :class:`ArrowRow` of one table merged into one slice of it."""
    out: list = []
    start = prev = None
    for r in rows:
        if isinstance(r, ArrowRow) and prev is not None and r.table is prev.table and r.index == prev.index + 1:
            prev = r
            continue
        if prev is not None:
            out.append(prev.table.slice(start.index, prev.index - start.index + 1))
            start = prev = None
        if isinstance(r, ArrowRow):
            start = prev = r
        else:
            out.append(r)
    if prev is not None:
        out.append(prev.table.slice(start.index, prev.index - start.index + 1))
    return out


class SourceRow(dict):
    """A row dict that knows the Arrow row it was decoded from (``source``), so it can be passed through."""

    __slots__ = ("source",)

    def __reduce__(self):  # picklable as a plain dict plus its source (crash-isolated stages pickle rows)
        return (_source_row, (dict(self), self.source))


def _source_row(values: dict, source: ArrowRow) -> SourceRow:
    r = SourceRow(values)
    r.source = source
    return r


def _binary_views(col: pa.Array, name: str) -> tuple[list[Any], np.ndarray]:
    """Per row: a numpy view of the value (typed where the schema gives a dtype), or None; and the value sizes."""
    n = len(col)
    if isinstance(col, pa.ChunkedArray):  # one chunk (a row group read) is used in place: combining would copy it
        col = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    off_type = np.int64 if col.type == pa.large_binary() else np.int32
    bufs = col.buffers()
    offsets = np.frombuffer(bufs[1], dtype=off_type)[col.offset : col.offset + n + 1].astype(np.int64)
    sizes = np.diff(offsets)
    valid = np.ones(n, bool) if col.null_count == 0 else col.is_valid().to_numpy(zero_copy_only=False)
    data = bufs[2]
    dtype = np.dtype(_ARRAYS[name][0]).newbyteorder("<") if name in _ARRAYS else None
    out: list[Any] = []
    for i in range(n):
        if not valid[i]:
            out.append(None)
            continue
        a, b = int(offsets[i]), int(offsets[i + 1])
        if dtype is None or (b - a) % dtype.itemsize:  # not whole elements: bytes, so the decoder's own error speaks
            out.append(data[a:b].to_pybytes() if b > a else b"")
        elif b == a:
            out.append(np.empty(0, dtype))
        else:
            view = np.frombuffer(data, dtype=dtype, count=(b - a) // dtype.itemsize, offset=a)
            view.flags.writeable = False  # like a view of bytes: the table's buffer is shared with passed-through rows
            out.append(view)
    return out, np.where(valid, sizes, 0)


def table_rows(table: pa.Table) -> list[SourceRow]:
    """The rows of ``table`` as dicts: binary columns as numpy views, other columns as Python values."""
    n = table.num_rows
    columns: dict[str, list[Any]] = {}
    nbytes = np.zeros(n, np.int64)
    for name, col in zip(table.column_names, table.columns, strict=True):
        if pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type):
            columns[name], sizes = _binary_views(col, name)
            nbytes += sizes
        else:
            columns[name] = col.to_pylist()
    rows: list[SourceRow] = []
    names = list(columns)
    for i, values in enumerate(zip(*(columns[k] for k in names), strict=True)):
        r = SourceRow(zip(names, values, strict=True))
        r.source = ArrowRow(table, i, int(nbytes[i]))
        rows.append(r)
    return rows

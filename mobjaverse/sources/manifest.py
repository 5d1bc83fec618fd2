"""The manifest: one row per candidate file, with what the source says about it.

Columns (Parquet, :data:`MANIFEST_SCHEMA`): ``path`` (a URL, or a path relative to the manifest's folder),
``sha256`` (expected content digest, when known), ``licence``, ``source_url`` (where a person finds the
file), ``source`` (``github``, ``sketchfab``, ...), ``file_type``, ``animated`` (the source's animation
hint: true, false or unknown), ``metadata_json`` (everything else the source holds), and, in manifests that
``mobjaverse fetch`` writes, ``fetch_status`` and ``fetch_message``. ``mobjaverse ingest --manifest`` reads
it so that every clip row carries its real licence and source.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from .. import storage
from ..shards import read_remote_table
from ..tasks.atomic import write_bytes_atomic

MANIFEST_SCHEMA = pa.schema(
    [
        pa.field("path", pa.string(), nullable=False),
        pa.field("sha256", pa.string()),
        pa.field("licence", pa.string()),
        pa.field("source_url", pa.string()),
        pa.field("source", pa.string()),
        pa.field("file_type", pa.string()),
        pa.field("animated", pa.bool_()),
        pa.field("metadata_json", pa.string()),
        pa.field("fetch_status", pa.string()),
        pa.field("fetch_message", pa.string()),
    ]
)


def write_manifest(path: str | os.PathLike, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` as a manifest, atomically (a local path or a URL)."""
    table = pa.Table.from_pylist([{k: r.get(k) for k in MANIFEST_SCHEMA.names} for r in rows], schema=MANIFEST_SCHEMA)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    loc = storage.normalise(path, write=True)
    if isinstance(loc, Path):
        write_bytes_atomic(loc, buf.getvalue())
    else:
        r = storage.Remote.of(loc)
        r.fs.pipe_file(r.path, buf.getvalue())


def read_manifest(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a manifest (missing optional columns read as None); a clear error naming the file."""
    loc = storage.normalise(path)
    try:
        if isinstance(loc, Path):
            table = pq.read_table(loc)
        else:
            table = read_remote_table(loc)
    except (OSError, pa.ArrowInvalid) as e:
        raise ValueError(f"{path}: not a readable manifest ({e})") from None
    if "path" not in table.column_names:
        raise ValueError(f"{path}: a manifest needs a 'path' column; it has {table.column_names}")
    rows = table.to_pylist()
    return [{k: r.get(k) for k in MANIFEST_SCHEMA.names} for r in rows]


def resolve(manifest: str | os.PathLike, entry: str) -> Path | str:
    """A manifest entry's file: URLs as they are, relative paths against the manifest's folder."""
    if storage.scheme(entry) not in (None, "file"):
        return storage.normalise(entry)
    p = storage.local_path(entry)
    if p.is_absolute():
        return p
    base = storage.normalise(manifest)
    if isinstance(base, Path):
        return base.parent / p
    return str(base).rsplit("/", 1)[0] + "/" + p.as_posix()

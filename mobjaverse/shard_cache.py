"""Memory-mapped Arrow IPC cache of Parquet shards: random access to single clips at memory speed.

Parquet is the storage and exchange format; decoding one of its row groups costs about 0.5 to 1 ms even
with one clip in it. :func:`materialize` converts each shard once into an uncompressed Arrow IPC file that
:class:`mobjaverse.shards.ShardReader` memory-maps (its ``cache_dir=`` argument).
"""

from __future__ import annotations

import hashlib
import logging
import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

log = logging.getLogger(__name__)

#: Target size of one record batch in the IPC cache (row groups are merged up to it).
CACHE_BATCH_BYTES = 64 << 20




def default_cache_dir(root: str | os.PathLike) -> Path:
    """``<root>/.cache`` when the dataset folder is local and writable, else a private per-user folder (0700)
    keyed by the dataset's location (never a predictable name under the shared temp folder)."""
    from . import storage

    if storage.is_remote(root):
        return storage.private_cache_dir("shards", str(root).rstrip("/"))
    root = storage.local_path(root).resolve()
    if os.access(root, os.W_OK):
        return root / ".cache"
    return storage.private_cache_dir("shards", str(root))


def _stem(shard) -> str:
    name = shard.name if isinstance(shard, Path) else str(shard).rsplit("/", 1)[-1]
    return name[: -len(".parquet")] if name.endswith(".parquet") else name


def _cache_name(shard) -> str:
    if isinstance(shard, Path):
        st = shard.stat()
        return f"{_stem(shard)}-{st.st_size}-{st.st_mtime_ns}.arrow"
    from . import storage

    fs, path = storage.filesystem(shard)
    info = fs.info(path)
    version = info.get("ETag") or info.get("etag") or info.get("mtime") or info.get("LastModified") or ""
    digest = hashlib.sha1(f"{info.get('size')}:{version}".encode()).hexdigest()[:16]
    return f"{_stem(shard)}-{info.get('size')}-{digest}.arrow"


def materialize(root: str | os.PathLike, table: str = "clips", cache_dir: str | os.PathLike | None = None,
                batch_bytes: int = CACHE_BATCH_BYTES) -> list[Path]:  # fmt: skip
    """Convert every shard of ``table`` once to an uncompressed Arrow IPC file, for memory-mapped reading.

    Cache files are named by the shard's name, size and modification time, so a rewritten shard gets a new
    cache file (the stale one is removed). Each is written under a temporary name and renamed, so concurrent
    readers (DataLoader workers, several jobs) never see half a file. Up-to-date files are reused.

    Args:
        root: dataset folder.
        table: which table.
        cache_dir: where the IPC files go (``<cache_dir>/<table>/``); :func:`default_cache_dir` when None.
        batch_bytes: row groups are merged into IPC record batches of about this many bytes.

    Returns:
        The cache files, in shard order.
    """
    from .shards import shard_files

    out_dir = Path(cache_dir if cache_dir is not None else default_cache_dir(root)) / table
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for shard in shard_files(root, table):
        target = out_dir / _cache_name(shard)
        if not target.is_file():
            for stale in out_dir.glob(f"{_stem(shard)}-*.arrow"):
                if stale.name.count("-") == target.name.count("-"):
                    stale.unlink(missing_ok=True)
            _convert(shard, target, batch_bytes)
        paths.append(target)
    return paths


def _convert(shard: Path, target: Path, batch_bytes: int) -> None:
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    if isinstance(shard, Path):
        pf = pq.ParquetFile(shard, memory_map=True)
    else:
        from . import storage

        fs, path = storage.filesystem(shard)
        pf = pq.ParquetFile(fs.open(path, "rb"))
    schema = pf.schema_arrow
    try:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, schema) as w:
            pending: list[pa.Table] = []
            size = 0
            for g in range(pf.metadata.num_row_groups):
                t = pf.read_row_group(g, use_threads=False)
                pending.append(t)
                size += t.nbytes
                if size >= batch_bytes:
                    _write_merged(w, pending, schema)
                    pending, size = [], 0
            _write_merged(w, pending, schema)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    log.debug("materialised %s -> %s", shard, target)


def _write_merged(w: pa.ipc.RecordBatchFileWriter, tables: list[pa.Table], schema: pa.Schema) -> None:
    if tables:
        t = pa.concat_tables(tables).combine_chunks()
        for b in t.to_batches():
            w.write_batch(b)

"""Memory-mapped Arrow IPC cache of Parquet shards: random access to single clips at memory speed.

Parquet is the storage and exchange format; decoding one of its row groups costs about 0.5 to 1 ms even
with one clip in it. :func:`materialize` converts each shard once into an uncompressed Arrow IPC file that
:class:`mobjaverse.shards.ShardReader` memory-maps (its ``cache_dir=`` argument).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from .shard_files import named, shard_files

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


def _source_stamp(shard) -> dict:
    """What a cache file must agree with to stand for ``shard``: its size, time, row count and footer digest
    (a remote shard: its name, whose cache file name already carries its size and version tag)."""
    if not isinstance(shard, Path):
        return {"name": str(shard)}
    st = shard.stat()
    with open(shard, "rb") as f:
        f.seek(max(0, st.st_size - (64 << 10)))
        tail = hashlib.sha256(f.read()).hexdigest()
    rows = pq.ParquetFile(shard).metadata.num_rows
    return {"name": shard.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "rows": rows, "tail_sha256": tail}


def _valid_cache(target: Path, shard: Path) -> bool:
    """Whether an existing cache file was made from ``shard`` as it is now (a stale or planted file is not)."""
    try:
        recorded = json.loads(_stamp_path(target).read_text())
        with pa.memory_map(str(target)) as src:
            r = pa.ipc.open_file(src)
            rows = sum(r.get_batch(b).num_rows for b in range(r.num_record_batches))
        stamp = _source_stamp(shard)
        return recorded == stamp and rows == stamp.get("rows", rows)
    except (OSError, ValueError, pa.ArrowException):
        return False


def _stamp_path(target: Path) -> Path:
    """The record beside a cache file of the shard it was made from (:func:`_source_stamp`)."""
    return target.with_name(target.name + ".source.json")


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
    # S3 and GCS give an ETag, the Hugging Face Hub a blob id (the content's git hash)
    version = (
        info.get("ETag")
        or info.get("etag")
        or info.get("blob_id")
        or info.get("generation")
        or info.get("mtime")
        or info.get("LastModified")
        or ""
    )
    digest = hashlib.sha1(f"{info.get('size')}:{version}".encode()).hexdigest()[:16]
    return f"{_stem(shard)}-{info.get('size')}-{digest}.arrow"


def materialize(
    root: str | os.PathLike,
    table: str = "clips",
    cache_dir: str | os.PathLike | None = None,
    batch_bytes: int = CACHE_BATCH_BYTES,
) -> list[Path]:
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

    Raises:
        ShardError: a shard that cannot be read (truncated, zeroed, a page whose checksum fails), naming it.
    """
    out_dir = Path(cache_dir if cache_dir is not None else default_cache_dir(root)) / table
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for shard in shard_files(root, table):
        target = out_dir / _cache_name(shard)
        if target.is_file() and not _valid_cache(target, shard):
            log.warning("%s does not match its shard %s: rebuilt", target, shard)
            target.unlink()
            _stamp_path(target).unlink(missing_ok=True)
        if not target.is_file():
            for stale in out_dir.glob(f"{_stem(shard)}-*.arrow"):
                if stale.name.count("-") == target.name.count("-"):
                    stale.unlink(missing_ok=True)
                    _stamp_path(stale).unlink(missing_ok=True)
            _convert(shard, target, batch_bytes)
        paths.append(target)
    return paths


def _convert(shard: Path, target: Path, batch_bytes: int) -> None:
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    with contextlib.ExitStack() as stack:
        if isinstance(shard, Path):
            with named(shard):  # a damaged shard is named on this path as on the plain Parquet one
                pf = pq.ParquetFile(shard, memory_map=True, page_checksum_verification=True)
        else:
            from . import storage

            # read in this thread and closed here: Arrow's threads never hold the Python file (see
            # shards.read_remote_table)
            fs, path = storage.filesystem(shard)
            with named(shard):
                pf = pq.ParquetFile(stack.enter_context(fs.open(path, "rb")), page_checksum_verification=True)
        stack.enter_context(pf)
        _convert_file(pf, shard, target, tmp, batch_bytes)
    log.debug("materialised %s -> %s", shard, target)


def _convert_file(pf: pq.ParquetFile, shard, target: Path, tmp: Path, batch_bytes: int) -> None:
    with named(shard):
        stamp = _source_stamp(shard)
        schema = pf.schema_arrow
    try:
        with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, schema) as w:
            pending: list[pa.Table] = []
            size = 0
            for g in range(pf.metadata.num_row_groups):
                with named(shard):
                    t = pf.read_row_group(g, use_threads=False)
                pending.append(t)
                size += t.nbytes
                if size >= batch_bytes:
                    _write_merged(w, pending, schema)
                    pending, size = [], 0
            _write_merged(w, pending, schema)
        stamp_tmp = tmp.with_name(tmp.name + ".json")
        stamp_tmp.write_text(json.dumps(stamp))
        os.replace(stamp_tmp, _stamp_path(target))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
        tmp.with_name(tmp.name + ".json").unlink(missing_ok=True)


def _write_merged(w: pa.ipc.RecordBatchFileWriter, tables: list[pa.Table], schema: pa.Schema) -> None:
    if tables:
        t = pa.concat_tables(tables).combine_chunks()
        for b in t.to_batches():
            w.write_batch(b)

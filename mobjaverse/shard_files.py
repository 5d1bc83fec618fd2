"""Which files make a table of a dataset folder, and the error that names a shard that cannot be read.

The lowest layer of shard IO: :mod:`mobjaverse.shards` (writing and reading) and :mod:`mobjaverse.shard_cache`
(the memory-mapped cache) both build on it, so neither needs the other to list shards or name their errors.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa

from . import storage


class ShardError(OSError):
    """A shard that cannot be read (truncated, zeroed, a page whose checksum fails): names the file and why."""


@contextmanager
def named(path: str | os.PathLike):
    """Re-raise a pyarrow read error inside the block as :class:`ShardError` naming ``path``."""
    try:
        yield
    except ShardError:
        raise
    except (pa.ArrowException, OSError) as e:
        raise ShardError(f"{path}: damaged or unreadable shard: {e}") from e


def shard_files(root: str | os.PathLike, table: str = "clips") -> list[Path]:
    """The finished shards of ``table`` under ``root`` (or in ``root`` itself when it holds them), sorted.

    ``root`` may be a URL (:mod:`mobjaverse.storage`); the shards are then URL strings.
    """
    if storage.is_remote(root):
        return _remote_shard_files(str(root), table)
    root = storage.local_path(root)
    d = root / table if (root / table).is_dir() else root
    return sorted(p for p in d.glob("*.parquet") if not p.name.startswith("."))


def _remote_shard_files(url: str, table: str) -> list:
    r = storage.Remote.of(url)
    base = f"{r.path.rstrip('/')}/{table}" if r.fs.isdir(f"{r.path.rstrip('/')}/{table}") else r.path.rstrip("/")
    names = [p for p in r.fs.glob(f"{base}/*.parquet") if not p.rsplit("/", 1)[-1].startswith(".")]
    return [r.url_of(p) for p in sorted(names)]

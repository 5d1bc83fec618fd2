"""``mobjaverse fetch MANIFEST --out RAW``: download a manifest's files, with checksums, resumably.

Each file goes to ``RAW/files/<sha256>.<type>`` (the expected digest names it; a digest of the URL when the
manifest has none), written under a temporary name and renamed once its SHA-256 matches, so a rerun skips
every file already there and intact and fetches only the rest. Rows of the sources the ``objaverse``
package serves (``github``, ``thingiverse``, ``sketchfab``, ``smithsonian``) go through its XL API
(``objaverse.xl.download_objects``, which knows how each source is fetched: repository clones at the
annotated commit, the Sketchfab mirror, ...); every other row (a direct ``http(s)://``, ``s3://``, ... URL or
a local path) through fsspec. ``RAW/manifest.parquet`` is written last: the fetched files with paths relative
to it, the others with ``fetch_status`` (``missing``, ``checksum_mismatch``, ``error``) and a message; give
it to ``mobjaverse ingest --manifest``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import shutil
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path, PurePosixPath
from typing import Any

from tqdm import tqdm

from .. import storage
from ..tasks.atomic import commit, read_json, tmp_name, write_json_atomic
from ..tasks.markers import file_digest
from .manifest import read_manifest, resolve, write_manifest

log = logging.getLogger(__name__)

OBJAVERSE_SOURCES = ("github", "thingiverse", "sketchfab", "smithsonian")
STATUS_DIR = "_fetch"


def target_for(raw: Path, row: dict[str, Any]) -> Path:
    key = (row.get("sha256") or hashlib.sha256(row["path"].encode()).hexdigest()).lower()
    ext = (row.get("file_type") or PurePosixPath(row["path"]).suffix.lstrip(".") or "bin").lower()
    if not key.isalnum() or not ext.isalnum():
        raise ValueError(f"manifest row {row['path']!r}: sha256 {key!r} / type {ext!r} is not a safe file name")
    return raw / "files" / f"{key}.{ext}"


def _intact(target: Path, sha: str | None) -> bool:
    return target.is_file() and (sha is None or file_digest(target) == sha.lower())


def _place(local: Path, target: Path, sha: str | None) -> str | None:
    """Copy ``local`` onto ``target`` atomically when its digest matches; returns the mismatching digest."""
    digest = file_digest(local)
    if sha is not None and digest != sha.lower():
        return digest
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(target)
    try:
        shutil.copyfile(local, tmp)
        commit(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return None


def _status(raw: Path, target: Path, status: str, message: str) -> None:
    write_json_atomic(raw / STATUS_DIR / f"{target.name}.json", {"status": status, "message": message})


# -- the objaverse package's handlers (module level: its pools pickle them) ---------------------------------
def _found(raw: str, targets: dict, local_path: str, file_identifier: str, sha256: str, metadata, **_) -> None:
    target = Path(targets[file_identifier])
    bad = _place(Path(local_path), target, sha256)
    if bad:
        _status(Path(raw), target, "checksum_mismatch", f"got {bad}")


def _modified(raw: str, targets: dict, local_path: str, file_identifier: str, new_sha256: str, old_sha256: str,
              metadata, **_) -> None:  # fmt: skip
    _status(Path(raw), Path(targets[file_identifier]), "checksum_mismatch",
            f"the source now serves other bytes (sha256 {new_sha256}, expected {old_sha256})")


def _missing(raw: str, targets: dict, file_identifier: str, sha256: str, metadata, **_) -> None:
    _status(Path(raw), Path(targets[file_identifier]), "missing", "the source no longer has this file")


def _via_objaverse(raw: Path, rows: list[dict[str, Any]], targets: dict[str, str], workers: int) -> None:
    try:
        import objaverse.xl as oxl
        import pandas as pd
    except ImportError as e:
        raise ImportError("fetching Objaverse-XL sources needs the objaverse package: pip install "
                          "'mobjaverse[sources]'") from e  # fmt: skip
    df = pd.DataFrame([{"fileIdentifier": r["path"], "sha256": r["sha256"], "source": r["source"]} for r in rows])
    oxl.download_objects(objects=df, download_dir=None, processes=max(1, workers),
                         handle_found_object=functools.partial(_found, str(raw), targets),
                         handle_modified_object=functools.partial(_modified, str(raw), targets),
                         handle_missing_object=functools.partial(_missing, str(raw), targets))  # fmt: skip


def _via_fsspec(raw: Path, manifest: str, row: dict[str, Any], target: Path) -> None:
    src = resolve(manifest, row["path"])
    try:
        with storage.local_copy(src) as local:
            bad = _place(local, target, row.get("sha256"))
    except FileNotFoundError as e:
        _status(raw, target, "missing", str(e))
        return
    except (OSError, ValueError, ImportError) as e:
        _status(raw, target, "error", f"{type(e).__name__}: {e}")
        return
    if bad:
        _status(raw, target, "checksum_mismatch", f"got sha256 {bad}, expected {row.get('sha256')}")


def fetch(manifest: str | os.PathLike, out: str | os.PathLike, *, workers: int = 4, via: str = "auto",
          progress: bool = True) -> Counter:  # fmt: skip
    """Fetch every file of ``manifest`` into the folder ``out``; returns counts by status."""
    if via not in ("auto", "objaverse", "fsspec"):
        raise ValueError(f"via must be auto, objaverse or fsspec, got {via!r}")
    raw = storage.local_path(out)
    rows = read_manifest(manifest)
    (raw / STATUS_DIR).mkdir(parents=True, exist_ok=True)
    targets = [target_for(raw, r) for r in rows]
    todo = [(r, t) for r, t in zip(rows, targets, strict=True) if not _intact(t, r.get("sha256"))]
    for _, t in todo:
        (raw / STATUS_DIR / f"{t.name}.json").unlink(missing_ok=True)
    use_objaverse = [(r, t) for r, t in todo
                     if via != "fsspec" and (r.get("source") or "") in OBJAVERSE_SOURCES]  # fmt: skip
    direct = [(r, t) for r, t in todo if (r, t) not in use_objaverse]
    log.info("fetch: %d files, %d already here, %d via objaverse, %d via fsspec", len(rows),
             len(rows) - len(todo), len(use_objaverse), len(direct))  # fmt: skip
    if use_objaverse:
        _via_objaverse(raw, [r for r, _ in use_objaverse], {r["path"]: str(t) for r, t in use_objaverse}, workers)
    with ThreadPoolExecutor(max(1, workers)) as pool, tqdm(total=len(direct), desc="fetch", unit="file",
                                                          disable=not progress) as bar:  # fmt: skip
        for _ in pool.map(lambda rt: _via_fsspec(raw, str(manifest), *rt), direct):
            bar.update(1)
    counts: Counter = Counter()
    out_rows = []
    for r, t in zip(rows, targets, strict=True):
        status_file = raw / STATUS_DIR / f"{t.name}.json"
        if t.is_file() and not status_file.exists():
            out_rows.append({**r, "path": t.relative_to(raw).as_posix(), "fetch_status": "ok", "fetch_message": None,
                             "source_url": r.get("source_url") or r["path"]})  # fmt: skip
            counts["ok"] += 1
        else:
            st = read_json(status_file) if status_file.exists() else {"status": "missing", "message": "not fetched"}
            out_rows.append({**r, "fetch_status": st["status"], "fetch_message": st["message"]})
            counts[st["status"]] += 1
    write_manifest(raw / "manifest.parquet", out_rows)
    log.info("fetch: %s", json.dumps(dict(counts)))
    return counts

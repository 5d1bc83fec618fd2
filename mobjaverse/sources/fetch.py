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

A glTF (or GLB) that names files beside itself (external buffers and images) gets them too, through the code
ingest uses for a remote glTF (:func:`mobjaverse.remote_input.fetch_references`), so the raw folder reads like
the source: the document goes to ``RAW/files/<sha256>/asset/<sha256>.gltf`` with its references at their
relative places under ``asset/``, and ``RAW/files/<sha256>/references.json`` records each one's path, size and
SHA-256. The folder is built under a temporary name and renamed when complete; a rerun trusts it only when the
document's digest and every recorded digest still match. The rules are remote ingest's, strictly: a URI that
leaves the document's folder (``..``, an absolute path, another scheme) refuses the document (``refused``,
``uri_escape``: nothing of it is kept), a reference the source lacks makes it ``missing``, ``data:`` URIs are
left in the document, and the sizes are limited (``Limits.max_file_bytes`` per file and for the document and
its references together, at most :data:`~mobjaverse.remote_input.MAX_REFERENCES` references: ``refused``,
``too_large``). One refused or missing document never stops the rest of the manifest.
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
from ..readers.base import DEFAULT_LIMITS, IngestError, Limits
from ..readers.references import external_uris
from ..remote_input import fetch_references
from ..tasks.atomic import TMP_SUFFIX, commit, read_json, tmp_name, write_json_atomic
from ..tasks.markers import file_digest
from .manifest import read_manifest, resolve, write_manifest

log = logging.getLogger(__name__)

OBJAVERSE_SOURCES = ("github", "thingiverse", "sketchfab", "smithsonian")
STATUS_DIR = "_fetch"
#: in ``files/<key>/``: the references fetched beside a document, with their sizes and digests
REFERENCES_FILE = "references.json"


def target_for(raw: Path, row: dict[str, Any]) -> Path:
    key = (row.get("sha256") or hashlib.sha256(row["path"].encode()).hexdigest()).lower()
    ext = (row.get("file_type") or PurePosixPath(row["path"]).suffix.lstrip(".") or "bin").lower()
    if not key.isalnum() or not ext.isalnum():
        raise ValueError(f"manifest row {row['path']!r}: sha256 {key!r} / type {ext!r} is not a safe file name")
    return raw / "files" / f"{key}.{ext}"


def folder_for(target: Path) -> Path:
    """Where a document that names files beside itself goes with them: ``files/<key>/`` (see the module)."""
    return target.with_suffix("")


def _document(target: Path) -> Path:
    return folder_for(target) / "asset" / target.name


def _intact(target: Path, sha: str | None) -> bool:
    return target.is_file() and (sha is None or file_digest(target) == sha.lower())


def _intact_folder(target: Path, sha: str | None) -> bool:
    """The document and every reference its record lists are there with the recorded sizes and digests."""
    record = folder_for(target) / REFERENCES_FILE
    if not record.is_file() or not _intact(_document(target), sha):
        return False
    asset = folder_for(target) / "asset"
    try:
        files = read_json(record)["files"]
    except (OSError, ValueError, KeyError):
        return False
    return all(
        (asset / f["path"]).is_file()
        and (asset / f["path"]).stat().st_size == f["size"]
        and file_digest(asset / f["path"]) == f["sha256"]
        for f in files
    )


def fetched_path(target: Path, sha: str | None) -> Path | None:
    """The fetched file of a row whose flat place is ``target``: there, or in its folder with its references."""
    if _intact(target, sha):
        return target
    if _intact_folder(target, sha):
        return _document(target)
    return None


def _local_fs(local: Path):
    import fsspec

    return fsspec.filesystem("file"), str(local)


def _place(local: Path, target: Path, sha: str | None, source=None, limits: Limits = DEFAULT_LIMITS) -> str | None:
    """Copy ``local`` onto ``target`` atomically when its digest matches; returns the mismatching digest.

    ``source``: ``(fsspec filesystem, path, URL)`` the document came from. A glTF/GLB that names files beside
    itself is placed in its folder (:func:`folder_for`) with them, fetched from beside ``source``; the
    :class:`IngestError` of a reference that escapes, is missing or is too large propagates, and nothing of the
    document is kept.
    """
    digest = file_digest(local)
    if sha is not None and digest != sha.lower():
        return digest
    target.parent.mkdir(parents=True, exist_ok=True)
    uris = external_uris(local, limits) if source is not None else []
    if uris:
        _place_with_references(local, target, source, limits, uris)
        target.unlink(missing_ok=True)  # a flat copy an earlier version of the source left
        return None
    tmp = tmp_name(target)
    try:
        shutil.copyfile(local, tmp)
        commit(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    shutil.rmtree(folder_for(target), ignore_errors=True)
    return None


def _place_with_references(local: Path, target: Path, source, limits: Limits, uris: list[str]) -> None:
    """Build ``files/<key>/`` in a temporary folder (the document, its references, their record); rename it."""
    fs, path, url = source
    final = folder_for(target)
    tmp = tmp_name(final)
    try:
        doc = tmp / "asset" / target.name
        doc.parent.mkdir(parents=True)
        shutil.copyfile(local, doc)
        refs = fetch_references(fs, path, doc, url, limits, [doc.stat().st_size], strict=True, uris=uris)
        asset = doc.parent.resolve()
        files = sorted({p.relative_to(asset).as_posix() for p in refs.values()})
        record = [{"path": f, "size": (asset / f).stat().st_size, "sha256": file_digest(asset / f)} for f in files]
        write_json_atomic(tmp / REFERENCES_FILE, {"document": target.name, "source": url, "files": record})
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    log.info("fetch: %s with %d referenced file(s)", url, len(files))


def _status(raw: Path, target: Path, status: str, message: str) -> None:
    write_json_atomic(raw / STATUS_DIR / f"{target.name}.json", {"status": status, "message": message})


# -- the objaverse package's handlers (module level: its pools pickle them) ---------------------------------
def _found(
    raw: str, targets: dict, limits: Limits, local_path: str, file_identifier: str, sha256: str, metadata, **_
) -> None:
    target = Path(targets[file_identifier])
    try:
        bad = _place(Path(local_path), target, sha256, (*_local_fs(Path(local_path)), file_identifier), limits)
    except IngestError as e:
        _status(Path(raw), target, _REFUSAL.get(e.reason, "refused"), f"{e.reason}: {e.message}")
        return
    if bad:
        _status(Path(raw), target, "checksum_mismatch", f"got {bad}")


def _modified(
    raw: str, targets: dict, local_path: str, file_identifier: str, new_sha256: str, old_sha256: str, metadata, **_
) -> None:
    _status(
        Path(raw),
        Path(targets[file_identifier]),
        "checksum_mismatch",
        f"the source now serves other bytes (sha256 {new_sha256}, expected {old_sha256})",
    )


def _missing(raw: str, targets: dict, file_identifier: str, sha256: str, metadata, **_) -> None:
    _status(Path(raw), Path(targets[file_identifier]), "missing", "the source no longer has this file")


def _via_objaverse(
    raw: Path, rows: list[dict[str, Any]], targets: dict[str, str], workers: int, limits: Limits
) -> None:
    try:
        import objaverse.xl as oxl
        import pandas as pd
    except ImportError as e:
        raise ImportError(
            "fetching Objaverse-XL sources needs the objaverse package: pip install 'mobjaverse[sources]'"
        ) from e
    df = pd.DataFrame([{"fileIdentifier": r["path"], "sha256": r["sha256"], "source": r["source"]} for r in rows])
    oxl.download_objects(
        objects=df,
        download_dir=None,
        processes=max(1, workers),
        handle_found_object=functools.partial(_found, str(raw), targets, limits),
        handle_modified_object=functools.partial(_modified, str(raw), targets),
        handle_missing_object=functools.partial(_missing, str(raw), targets),
    )


#: the fetch status of a document refused by its references (``missing_file``: the source lacks one)
_REFUSAL = {"missing_file": "missing"}


def _via_fsspec(raw: Path, manifest: str, limits: Limits, row: dict[str, Any], target: Path) -> None:
    src = resolve(manifest, row["path"])
    try:
        fs, path = storage.filesystem(str(src)) if storage.is_remote(str(src)) else _local_fs(Path(src))
        with storage.local_copy(src) as local:
            bad = _place(local, target, row.get("sha256"), (fs, path, str(src)), limits)
    except IngestError as e:
        _status(raw, target, _REFUSAL.get(e.reason, "refused"), f"{e.reason}: {e.message}")
        return
    except FileNotFoundError as e:
        _status(raw, target, "missing", str(e))
        return
    except (OSError, ValueError, ImportError) as e:
        _status(raw, target, "error", f"{type(e).__name__}: {e}")
        return
    if bad:
        _status(raw, target, "checksum_mismatch", f"got sha256 {bad}, expected {row.get('sha256')}")


def fetch(
    manifest: str | os.PathLike,
    out: str | os.PathLike,
    *,
    workers: int = 4,
    via: str = "auto",
    progress: bool = True,
    limits: Limits = DEFAULT_LIMITS,
) -> Counter:
    """Fetch every file of ``manifest`` into the folder ``out``; returns counts by status.

    ``limits``: the size limits on a glTF's references (``max_file_bytes``), as ingest applies them.
    """
    if via not in ("auto", "objaverse", "fsspec"):
        raise ValueError(f"via must be auto, objaverse or fsspec, got {via!r}")
    raw = storage.local_path(out)
    rows = read_manifest(manifest)
    (raw / STATUS_DIR).mkdir(parents=True, exist_ok=True)
    for stale in (raw / "files").glob(f".*{TMP_SUFFIX}") if (raw / "files").is_dir() else ():  # a killed run's
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)
    targets = [target_for(raw, r) for r in rows]
    todo = [(r, t) for r, t in zip(rows, targets, strict=True) if fetched_path(t, r.get("sha256")) is None]
    for _, t in todo:
        (raw / STATUS_DIR / f"{t.name}.json").unlink(missing_ok=True)
    use_objaverse = [(r, t) for r, t in todo if via != "fsspec" and (r.get("source") or "") in OBJAVERSE_SOURCES]
    direct = [(r, t) for r, t in todo if (r, t) not in use_objaverse]
    log.info(
        "fetch: %d files, %d already here, %d via objaverse, %d via fsspec",
        len(rows),
        len(rows) - len(todo),
        len(use_objaverse),
        len(direct),
    )
    if use_objaverse:
        _via_objaverse(
            raw, [r for r, _ in use_objaverse], {r["path"]: str(t) for r, t in use_objaverse}, workers, limits
        )
    with (
        ThreadPoolExecutor(max(1, workers)) as pool,
        tqdm(total=len(direct), desc="fetch", unit="file", disable=not progress) as bar,
    ):
        for _ in pool.map(lambda rt: _via_fsspec(raw, str(manifest), limits, *rt), direct):
            bar.update(1)
    counts: Counter = Counter()
    out_rows = []
    for r, t in zip(rows, targets, strict=True):
        status_file = raw / STATUS_DIR / f"{t.name}.json"
        got = None if status_file.exists() else t if t.is_file() else _document(t) if _document(t).is_file() else None
        if got is not None:
            out_rows.append(
                {
                    **r,
                    "path": got.relative_to(raw).as_posix(),
                    "fetch_status": "ok",
                    "fetch_message": None,
                    "source_url": r.get("source_url") or r["path"],
                }
            )
            counts["ok"] += 1
        else:
            st = read_json(status_file) if status_file.exists() else {"status": "missing", "message": "not fetched"}
            out_rows.append({**r, "fetch_status": st["status"], "fetch_message": st["message"]})
            counts[st["status"]] += 1
    write_manifest(raw / "manifest.parquet", out_rows)
    log.info("fetch: %s", json.dumps(dict(counts)))
    return counts

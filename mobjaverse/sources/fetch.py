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
import re
import shutil
import tempfile
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path, PurePosixPath
from typing import Any

from tqdm import tqdm

from .. import storage
from ..readers.base import DEFAULT_LIMITS, IngestError, Limits
from ..readers.references import external_uris
from ..remote_input import fetch_file, fetch_references
from ..tasks.atomic import TMP_SUFFIX, commit, read_json, tmp_name, write_json_atomic
from ..tasks.markers import file_digest
from .manifest import read_manifest, resolve, write_manifest

log = logging.getLogger(__name__)

OBJAVERSE_SOURCES = ("github", "thingiverse", "sketchfab", "smithsonian")
STATUS_DIR = "_fetch"
#: in ``files/<key>/``: the references fetched beside a document, with their sizes and digests
REFERENCES_FILE = "references.json"


_SHA256 = re.compile(r"[0-9a-f]{64}")
_FILE_TYPE = re.compile(r"[a-z0-9]{1,16}")


def target_for(raw: Path, row: dict[str, Any]) -> Path:
    """``RAW/files/<sha256>.<type>``; ValueError when the row's sha256 is not 64 hex digits or its type is not
    1 to 16 letters and digits (what the manifest schema allows)."""
    sha = row.get("sha256")
    if sha is not None and not (isinstance(sha, str) and _SHA256.fullmatch(sha.lower())):
        raise ValueError(f"manifest row {row['path']!r}: sha256 {str(sha)[:80]!r} is not 64 hex digits")
    key = (sha or hashlib.sha256(row["path"].encode()).hexdigest()).lower()
    given = row.get("file_type")
    ext = (given or PurePosixPath(row["path"]).suffix.lstrip(".") or "bin").lower()
    if not _FILE_TYPE.fullmatch(ext):
        if given:
            raise ValueError(f"manifest row {row['path']!r}: file_type {str(given)[:40]!r} is not 1 to 16 letters")
        ext = "bin"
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


class _RootedFiles:
    """The local files :func:`~mobjaverse.remote_input.fetch_file` may read: those inside ``root`` only.

    A path is resolved first (symbolic links followed), so neither ``..`` nor a link leads out of the folder.
    """

    def __init__(self, root: Path):
        self.root = root.resolve()

    def inside(self, path: str | Path) -> Path:
        real = Path(path).resolve()
        if not real.is_relative_to(self.root):
            raise IngestError("uri_escape", f"{path} resolves outside the manifest's folder {self.root}", str(path))
        return real

    def info(self, path: str) -> dict[str, Any]:
        real = self.inside(path)
        st = real.stat()
        return {"type": "directory" if real.is_dir() else "file", "size": st.st_size}

    def open(self, path: str, mode: str = "rb"):
        if mode != "rb":
            raise ValueError("local sources are read only")
        return open(self.inside(path), "rb")


def _place(local: Path, target: Path, sha: str | None, source=None, limits: Limits = DEFAULT_LIMITS) -> str | None:
    """Copy ``local`` onto ``target`` atomically when its digest matches; returns the mismatching digest.

    ``source``: ``(fsspec filesystem, path, URL)`` the document came from. A glTF/GLB that names files beside
    itself is placed in its folder (:func:`folder_for`) with them, fetched from beside ``source``; the
    :class:`IngestError` of a reference that escapes, is missing or is too large propagates, and nothing of the
    document is kept.
    """
    limits.check("file_bytes", local.stat().st_size, str(local), "the file")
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
    local = Path(local_path)
    try:
        if local.is_symlink():  # a repository may hold links to anywhere on this machine
            raise IngestError("uri_escape", f"{file_identifier} is a symbolic link in its source", file_identifier)
        # the document's references are read from its own folder of the download only, links not followed out
        bad = _place(local, target, sha256, (_RootedFiles(local.parent), str(local), file_identifier), limits)
    except IngestError as e:
        _status(Path(raw), target, _REFUSAL.get(e.reason, "refused"), f"{e.reason}: {e.message}")
        return
    except Exception as e:  # this file's failure, not the package's run
        _status(Path(raw), target, "error", f"{type(e).__name__}: {e}"[:1000])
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


def _local_source(root: Path | None, entry: str) -> Path:
    """The file a local row names, which must lie inside ``root`` (IngestError ``uri_escape`` otherwise)."""
    p = storage.local_path(entry)
    if root is None:
        raise IngestError("uri_escape", f"{entry!r} is a local path in a manifest that is not local", entry)
    rooted = _RootedFiles(root)
    real = rooted.inside(p if p.is_absolute() else root / p)
    if not real.exists():
        raise FileNotFoundError(f"{entry}: no such file under {rooted.root}")
    if not real.is_file():
        raise IngestError("uri_escape", f"{entry!r} is not a regular file", entry)
    return real


def _via_fsspec(
    raw: Path, manifest: str, root: Path | None, limits: Limits, row: dict[str, Any], target: Path
) -> None:
    """Fetch one row; whatever goes wrong is that row's status, never the manifest's end."""
    sha = row.get("sha256")
    entry = row["path"]
    try:
        if storage.scheme(entry) in (None, "file"):
            if root is not None or storage.scheme(entry) == "file" or storage.local_path(entry).is_absolute():
                src = _local_source(root, entry)
                bad = _place(src, target, sha, (_RootedFiles(root), str(src), str(src)), limits)
                if bad:  # never the digest itself: it would tell a local file's content to whoever reads this
                    _status(raw, target, "checksum_mismatch", f"the file's sha256 is not the manifest's {sha}")
                return
            # a relative path in a remote manifest: the object beside the manifest
        url = str(resolve(manifest, row["path"]))
        fs, path = storage.filesystem(url)
        with tempfile.TemporaryDirectory(prefix="mobjaverse-fetch-") as d:
            local = Path(d) / "asset" / (storage.basename(url) or "file")
            fetch_file(fs, path, local, url, limits, [0], "the file")
            bad = _place(local, target, sha, (fs, path, url), limits)
        if bad:
            _status(raw, target, "checksum_mismatch", f"got sha256 {bad}, expected {sha}")
    except IngestError as e:
        _status(raw, target, _REFUSAL.get(e.reason, "refused"), f"{e.reason}: {e.message}")
    except FileNotFoundError as e:
        _status(raw, target, "missing", str(e))
    except Exception as e:  # a store's own error types (HTTP client, redirects, short bodies): this row's failure
        _status(raw, target, "error", f"{type(e).__name__}: {e}"[:1000])


def _routed_to_objaverse(row: dict[str, Any], via: str) -> bool:
    """Rows of the objaverse package's sources whose path is a web URL (its API parses those; a local path or
    a ``file://`` URL in such a row is fetched like any other local row)."""
    return (
        via != "fsspec"
        and (row.get("source") or "") in OBJAVERSE_SOURCES
        and storage.scheme(row["path"]) in ("http", "https")
    )


def fetch(
    manifest: str | os.PathLike,
    out: str | os.PathLike,
    *,
    workers: int = 4,
    via: str = "auto",
    progress: bool = True,
    limits: Limits = DEFAULT_LIMITS,
    local_root: str | os.PathLike | None = None,
) -> Counter:
    """Fetch every file of ``manifest`` into the folder ``out``; returns counts by status.

    ``limits``: ``max_file_bytes`` for each file and for a glTF with its references, held while the bytes
    stream. ``local_root``: the folder local rows must lie in (default: the manifest's folder).
    """
    if via not in ("auto", "objaverse", "fsspec"):
        raise ValueError(f"via must be auto, objaverse or fsspec, got {via!r}")
    raw = storage.local_path(out)
    rows = read_manifest(manifest)
    if local_root is not None:
        root: Path | None = Path(local_root)
    else:
        base = storage.normalise(manifest)
        root = base.parent if isinstance(base, Path) else None
    (raw / STATUS_DIR).mkdir(parents=True, exist_ok=True)
    for stale in (raw / "files").glob(f".*{TMP_SUFFIX}") if (raw / "files").is_dir() else ():  # a killed run's
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)
    targets: list[Path | None] = []
    invalid: dict[int, str] = {}
    for k, r in enumerate(rows):
        try:
            targets.append(target_for(raw, r))
        except ValueError as e:  # a row the schema does not allow: its own failure row
            targets.append(None)
            invalid[k] = str(e)
    todo = [
        (r, t)
        for r, t in zip(rows, targets, strict=True)
        if t is not None and fetched_path(t, r.get("sha256")) is None
    ]
    for _, t in todo:
        (raw / STATUS_DIR / f"{t.name}.json").unlink(missing_ok=True)
    use_objaverse = [(r, t) for r, t in todo if _routed_to_objaverse(r, via)]
    direct = [(r, t) for r, t in todo if not _routed_to_objaverse(r, via)]
    log.info(
        "fetch: %d files, %d already here, %d via objaverse, %d via fsspec, %d refused",
        len(rows),
        len(rows) - len(todo) - len(invalid),
        len(use_objaverse),
        len(direct),
        len(invalid),
    )
    if use_objaverse:
        try:
            _via_objaverse(
                raw, [r for r, _ in use_objaverse], {r["path"]: str(t) for r, t in use_objaverse}, workers, limits
            )
        except ImportError:
            raise
        except Exception as e:  # the package failed as a whole: each of its rows not placed yet fails alone
            log.warning("fetch: the objaverse package failed: %s", e, exc_info=True)
            for r, t in use_objaverse:
                if fetched_path(t, r.get("sha256")) is None and not (raw / STATUS_DIR / f"{t.name}.json").exists():
                    _status(raw, t, "error", f"objaverse package: {type(e).__name__}: {e}"[:1000])
    with (
        ThreadPoolExecutor(max(1, workers)) as pool,
        tqdm(total=len(direct), desc="fetch", unit="file", disable=not progress) as bar,
    ):
        for _ in pool.map(lambda rt: _via_fsspec(raw, str(manifest), root, limits, *rt), direct):
            bar.update(1)
    counts: Counter = Counter()
    out_rows = []
    for k, (r, t) in enumerate(zip(rows, targets, strict=True)):
        if t is None:
            out_rows.append({**r, "fetch_status": "refused", "fetch_message": invalid[k]})
            counts["refused"] += 1
            continue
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

"""A remote input file, and the files it names beside itself, downloaded for a reader.

The readers read local files. Ingest gives them a remote input (``s3://``, ``gs://``, ``hf://``, any fsspec URL)
as a download into a private temporary folder, removed after the read. A glTF (or GLB) whose buffers or images
are separate files gets them too, each fetched from beside the document into the same relative place in the
folder, so the reader resolves them exactly as it does for a local file. The rules are those of a local read:

- only relative URIs inside the document's folder are followed (:func:`~mobjaverse.readers.base.safe_join`):
  ``..`` escapes, absolute paths and URIs with a scheme (``file:``, ``http:``, ``s3:``) are never fetched, and
  the reader then refuses the file with ``uri_escape`` as it would locally;
- a referenced file missing on the remote is not an error here: the reader reports ``missing_file``;
- sizes are checked before anything is downloaded: each file against ``Limits.max_file_bytes``, the whole
  download (the document and its references together) against the same figure, and at most
  :data:`MAX_REFERENCES` referenced files (``too_large``).
"""

from __future__ import annotations

import contextlib
import posixpath
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from . import storage
from .readers.base import DEFAULT_LIMITS, IngestError, Limits, safe_join
from .readers.references import external_uris

#: the most files one remote document may name beside itself (buffers and images together)
MAX_REFERENCES = 1024


def _size(fs, path: str) -> int | None:
    """The size of the object ``path`` as the store reports it (None when it does not say)."""
    info = fs.info(path)
    if info.get("type") == "directory":
        raise IsADirectoryError(f"{path} is a folder on the store, not a file")
    size = info.get("size")
    return int(size) if size is not None else None


def _fetch(fs, path: str, target: Path, url: str, limits: Limits, used: list[int], what: str) -> None:
    """Download ``path`` to ``target`` within the per-file limit and the whole download's (``used[0]`` so far)."""
    total = "the file and its references"
    size = _size(fs, path)
    if size is not None:
        limits.check("file_bytes", size, url, what)
        limits.check("file_bytes", used[0] + size, url, total)
    target.parent.mkdir(parents=True, exist_ok=True)
    fs.get_file(path, str(target))
    got = target.stat().st_size
    used[0] += got
    limits.check("file_bytes", got, url, what)  # a store that reported no size, or the wrong one
    limits.check("file_bytes", used[0], url, total)


def _fetch_references(fs, path: str, local: Path, url: str, limits: Limits, used: list[int]) -> int:
    """Fetch what the document ``local`` (downloaded from ``path``) names beside itself; returns how many."""
    uris = external_uris(local, limits)
    if len(uris) > MAX_REFERENCES:
        raise IngestError("too_large", f"{len(uris)} referenced files exceed the limit of {MAX_REFERENCES}", url)
    folder = local.parent.resolve()
    fetched = 0
    for uri in uris:
        try:
            target = safe_join(folder, uri, url)
        except IngestError:
            continue  # never followed; the reader refuses the file with this reason
        rel = target.relative_to(folder).as_posix()
        if rel == "." or target.exists():
            continue
        source = posixpath.join(posixpath.dirname(path), rel)
        try:
            _fetch(fs, source, target, url, limits, used, f"referenced file {uri!r}")
        except (FileNotFoundError, IsADirectoryError):
            continue  # the reader reports it missing, as for a local file
        fetched += 1
    return fetched


@contextlib.contextmanager
def fetch_input(location: str | Path, limits: Limits = DEFAULT_LIMITS) -> Iterator[Path]:
    """A local file to read for ``location``: itself when local, else a download with its references.

    Raises:
        IngestError: ``too_large`` (a size or count limit), naming the URL.
        OSError / ImportError: the store could not be reached, or its filesystem package is missing.
    """
    if isinstance(location, Path) or not storage.is_remote(location):
        yield storage.local_path(location)
        return
    url = str(location)
    fs, path = storage.filesystem(url)
    d = Path(tempfile.mkdtemp(prefix="mobjaverse-fetch-"))
    try:
        # the document sits in a subfolder, so that nothing it names can land beside the temporary folder
        target = d / "asset" / storage.basename(url)
        used = [0]
        _fetch(fs, path, target, url, limits, used, "the file")
        _fetch_references(fs, path, target, url, limits, used)
        yield target
    finally:
        shutil.rmtree(d, ignore_errors=True)

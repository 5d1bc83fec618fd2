"""A remote input file, and the files it names beside itself, downloaded for a reader.

The readers read local files. Ingest gives them a remote input (``s3://``, ``gs://``, ``hf://``, any fsspec URL)
as a download into a private temporary folder, removed after the read. A glTF (or GLB) whose buffers or images
are separate files gets them too, each fetched from beside the document into the same relative place in the
folder, so the reader resolves them exactly as it does for a local file. The rules are those of a local read:

- only relative URIs inside the document's folder are followed (:func:`~mobjaverse.readers.base.safe_join`):
  ``..`` escapes, absolute paths and URIs with a scheme (``file:``, ``http:``, ``s3:``) are never fetched, and
  the reader then refuses the file with ``uri_escape`` as it would locally;
- a referenced file missing on the remote is not an error here: the reader reports ``missing_file``;
- sizes are checked before anything is downloaded, and again while the bytes stream (a store that reports
  no size, or a wrong one, is cut at the limit): each file against ``Limits.max_file_bytes``, the whole
  download (the document and its references together) against the same figure, and at most
  :data:`MAX_REFERENCES` referenced files (``too_large``).

``mobjaverse fetch`` (:mod:`mobjaverse.sources.fetch`) fetches a manifest's glTF references with the same two
functions (:func:`fetch_file`, :func:`fetch_references`), strictly: there a reference that escapes or is missing
refuses the document instead of being left to the reader.
"""

from __future__ import annotations

import contextlib
import os
import posixpath
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from . import storage
from .readers.base import DEFAULT_LIMITS, IngestError, Limits, safe_join
from .readers.references import external_uris
from .tasks.atomic import tmp_name

#: the most files one remote document may name beside itself (buffers and images together)
MAX_REFERENCES = 1024
#: bytes read from a store at a time
CHUNK = 1 << 20


def _size(fs, path: str) -> int | None:
    """The size of the object ``path`` as the store reports it (None when it does not say)."""
    info = fs.info(path)
    if info.get("type") == "directory":
        raise IsADirectoryError(f"{path} is a folder on the store, not a file")
    size = info.get("size")
    return int(size) if size is not None else None


def _open_stream(fs, path: str):
    """``path`` opened for one read from start to end: over HTTP a streaming file (servers need not support
    range requests, which fsspec's random-access file requires)."""
    protocols = fs.protocol if isinstance(fs.protocol, tuple | list) else (fs.protocol,)
    if any(p in ("http", "https") for p in protocols):
        return fs.open(path, "rb", block_size=0)
    return fs.open(path, "rb")


def fetch_file(fs, path: str, target: Path, url: str, limits: Limits, used: list[int], what: str) -> None:
    """Download ``path`` to ``target`` within the per-file limit and the whole download's (``used[0]`` so far).

    The limits hold while the bytes stream, whatever the store reports: a size it reports is checked before
    the download, and a body it does not size (chunked, or a size it misreports) is cut at the limit. A body
    shorter than the size the store reported is an ``OSError``. The bytes go to a temporary name beside
    ``target``, renamed once complete and within the limits, so a ``target`` that exists is whole.
    """
    total = "the file and its references"
    size = _size(fs, path)
    if size is not None:
        limits.check("file_bytes", size, url, what)
        limits.check("file_bytes", used[0] + size, url, total)
    cap = max(0, min(limits.max_file_bytes, limits.max_file_bytes - used[0]))
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_name(target)
    got = 0
    try:
        with _open_stream(fs, path) as src, open(tmp, "wb") as dst:
            while True:
                chunk = src.read(min(CHUNK, cap + 1 - got))
                if not chunk:
                    break
                got += len(chunk)
                if got > cap:  # the store said less, or nothing: stop reading here
                    limits.check("file_bytes", got, url, what)
                    limits.check("file_bytes", used[0] + got, url, total)
                dst.write(chunk)
        if size is not None and got < size:
            raise OSError(f"{url}: {what} ended after {got} of the {size} bytes the store reported")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    used[0] += got


def fetch_references(
    fs,
    path: str,
    local: Path,
    url: str,
    limits: Limits = DEFAULT_LIMITS,
    used: list[int] | None = None,
    strict: bool = False,
    uris: list[str] | None = None,
) -> dict[str, Path]:
    """Fetch what the document ``local`` (downloaded from ``path`` on ``fs``) names beside itself.

    Returns ``{uri: local file}`` for every reference now beside ``local`` (fetched, or there already). ``used``
    holds the bytes downloaded so far (the document's, for the whole download's limit). Without ``strict``, a
    URI that leaves the folder is not followed and a reference the store lacks is skipped: the reader reports
    them (``uri_escape``, ``missing_file``), as for a local file. With ``strict`` (``mobjaverse fetch``, which
    must leave a folder that reads), both raise :class:`IngestError` with those reasons, naming the URI.
    ``uris``: the document's external URIs when the caller has read them already.
    """
    used = [local.stat().st_size] if used is None else used
    uris = external_uris(local, limits) if uris is None else uris
    if len(uris) > MAX_REFERENCES:
        raise IngestError("too_large", f"{len(uris)} referenced files exceed the limit of {MAX_REFERENCES}", url)
    folder = local.parent.resolve()
    got: dict[str, Path] = {}
    for uri in uris:
        try:
            target = safe_join(folder, uri, url)
        except IngestError:
            if strict:
                raise
            continue  # never followed; the reader refuses the file with this reason
        rel = target.relative_to(folder).as_posix()
        if rel == ".":
            if strict:
                raise IngestError("uri_escape", f"URI {uri!r} names the document's folder, not a file", url)
            continue
        if not target.exists():
            source = posixpath.join(posixpath.dirname(path), rel)
            try:
                fetch_file(fs, source, target, url, limits, used, f"referenced file {uri!r}")
            except (FileNotFoundError, IsADirectoryError):
                if strict:
                    raise IngestError("missing_file", f"referenced file {uri!r} is not on the source", url) from None
                continue  # the reader reports it missing, as for a local file
        got[uri] = target
    return got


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
        fetch_file(fs, path, target, url, limits, used, "the file")
        fetch_references(fs, path, target, url, limits, used)
        yield target
    finally:
        shutil.rmtree(d, ignore_errors=True)

"""Where data lives: local paths, ``file://`` URLs, and object storage (``s3://``, ``gs://``, ``hf://``,
``memory://``) through fsspec -- never a hand-written client.

Every place that takes a path takes a URL too and goes through :func:`parse`: a local path or ``file://`` URL
becomes a :class:`~pathlib.Path`; a known remote scheme gives an fsspec filesystem and the path inside it; a
string that looks like a URL with any other scheme is an error (it never becomes a local folder named
``foo:``). The filesystem packages are optional: ``s3fs`` and ``gcsfs`` (the ``storage`` extra) for ``s3://`` and
``gs://``, ``huggingface_hub`` (the ``publish`` extra) for ``hf://``; a missing one is an ImportError naming what
to install.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

#: Remote schemes (read and write); ``http(s)`` is read-only (sources and fetch).
REMOTE_SCHEMES = ("s3", "gs", "gcs", "hf", "memory")
READ_ONLY_SCHEMES = ("http", "https")
_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*)://")
_PACKAGES = {
    "s3": "s3fs (pip install 'mobjaverse[storage]')",
    "gs": "gcsfs (pip install 'mobjaverse[storage]')",
    "gcs": "gcsfs (pip install 'mobjaverse[storage]')",
    "hf": "huggingface_hub (pip install 'mobjaverse[publish]')",
    "http": "aiohttp (pip install aiohttp)",
    "https": "aiohttp (pip install aiohttp)",
}


class UnsupportedURL(ValueError):
    """A URL whose scheme this project does not read or write."""


def scheme(location: str | os.PathLike) -> str | None:
    """The URL scheme of ``location`` (lower case), or None for a plain path."""
    if isinstance(location, os.PathLike):
        return None
    m = _URL.match(str(location))
    return m.group(1).lower() if m else None


def is_remote(location: str | os.PathLike) -> bool:
    """True for a URL on object storage (any scheme but ``file``); raises for unknown schemes."""
    s = scheme(location)
    if s is None or s == "file":
        return False
    _check(s, str(location))
    return True


def _check(s: str, location: str, write: bool = False) -> None:
    known = REMOTE_SCHEMES + (() if write else READ_ONLY_SCHEMES)
    if s not in known and s != "file":
        raise UnsupportedURL(
            f"{location}: unknown URL scheme {s!r}; use a local path, file://, or one of "
            f"{', '.join(f'{k}://' for k in known)}"
        )


def local_path(location: str | os.PathLike) -> Path:
    """A local path or ``file://`` URL as a Path; raises for remote URLs and unknown schemes."""
    s = scheme(location)
    if s is None:
        return Path(location)
    if s == "file":
        u = urlparse(str(location))
        if u.netloc not in ("", "localhost"):
            raise UnsupportedURL(
                f"{location}: a file:// URL names a local path (file:///abs/path), not host {u.netloc!r}"
            )
        return Path(unquote(u.path))
    _check(s, str(location))
    raise ValueError(f"{location}: a local path is needed here, not a {s}:// URL")


def normalise(location: str | os.PathLike, write: bool = False) -> str | Path:
    """A Path for local locations (``file://`` included), the URL string for remote ones; checks the scheme."""
    s = scheme(location)
    if s is None or s == "file":
        return local_path(location)
    _check(s, str(location), write)
    return str(location).rstrip("/")


def filesystem(url: str):
    """``(fsspec filesystem, path inside it)`` for a remote URL."""
    s = scheme(url)
    if s is None or s == "file":
        raise ValueError(f"{url}: not a remote URL")
    _check(s, url)
    try:
        import fsspec
    except ImportError as e:
        raise ImportError("object storage needs fsspec: pip install 'mobjaverse[storage]'") from e
    try:
        return fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as e:
        if isinstance(e, ValueError) and "Protocol not known" not in str(e):
            raise
        raise ImportError(f"{s}:// needs {_PACKAGES.get(s, 'its fsspec filesystem package')}") from e


def join(base: str | Path, *parts: str) -> str | Path:
    """``base / parts`` for Paths, ``base/parts`` for URLs."""
    if isinstance(base, Path):
        return base.joinpath(*parts)
    return "/".join([base.rstrip("/"), *parts])


def basename(location: str | Path) -> str:
    return location.name if isinstance(location, Path) else str(location).rstrip("/").rsplit("/", 1)[-1]


@dataclass(frozen=True)
class Remote:
    """A remote location: the filesystem, the path inside it, and the URL it came from."""

    fs: object
    path: str
    url: str

    @classmethod
    def of(cls, url: str) -> Remote:
        fs, path = filesystem(url)
        return cls(fs, path, url.rstrip("/"))

    def url_of(self, path: str) -> str:
        """The URL of ``path`` (a path inside this filesystem)."""
        return self.fs.unstrip_protocol(path)


@contextlib.contextmanager
def local_copy(location: str | Path) -> Iterator[Path]:
    """A local file with the content of ``location``: itself when local, else a temporary download."""
    if isinstance(location, Path) or not is_remote(location):
        yield local_path(location)
        return
    fs, path = filesystem(str(location))
    d = Path(tempfile.mkdtemp(prefix="mobjaverse-fetch-"))
    try:
        target = d / basename(str(location))
        fs.get_file(path, str(target))
        yield target
    finally:
        shutil.rmtree(d, ignore_errors=True)


def private_cache_dir(kind: str, key: str) -> Path:
    """A per-user folder for ``kind`` (mode 0700), one subfolder per ``key`` (a URL): never a shared temp name."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mobjaverse" / kind
    base.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(base, 0o700)
    d = base / hashlib.sha256(key.encode()).hexdigest()[:24]
    d.mkdir(exist_ok=True, mode=0o700)
    return d

"""What every reader shares: the error type, limits on untrusted input, ids, paths and time grids."""

from __future__ import annotations

import contextvars
import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data import InvalidData


class IngestError(Exception):
    """A source file that cannot be ingested. ``reason`` is a short code counted in the failures table.

    Common reasons: ``empty_file``, ``truncated``, ``parse_error``, ``cyclic_hierarchy``, ``uri_escape``,
    ``buffer_overrun``, ``non_finite``, ``no_skeleton``, ``no_animation``, ``too_large``, ``unsupported_format``,
    ``timeout``, ``worker_crashed``, ``missing_dependency``.
    """

    def __init__(self, reason: str, message: str, path: str | os.PathLike | None = None):
        self.reason = reason
        self.message = message
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {reason}: {message}" if self.path else f"{reason}: {message}")


@dataclass(frozen=True)
class Limits:
    """Caps on untrusted input, checked before the expensive work."""

    max_file_bytes: int = 2 << 30
    max_joints: int = 4096  # the curation stage applies the real window, [2, 128] by default
    max_frames: int = 200_000
    max_vertices: int = 5_000_000
    max_faces: int = 10_000_000
    max_nodes: int = 100_000
    max_duration_s: float = 3600.0
    #: sampled frames x evaluated joints of one clip: what its arrays (and the world matrices behind them,
    #: 128 bytes a joint-frame) cost, estimated before anything is allocated
    max_joint_frames: int = 10_000_000
    #: folders a file may be reached through by symbolic links (ingest sets its input roots); empty: any
    allowed_roots: tuple[str, ...] = ()

    def check(self, what: str, count: float, path=None, context: str | None = None) -> None:
        """Raise ``too_large`` when ``count`` exceeds the cap ``max_<what>`` (``joints``, ``frames``, ...).

        The one wording of every size check: ``"[context: ]<count> <what> exceed the limit of <cap>"``.
        """
        cap = getattr(self, f"max_{what}")
        if count > cap:
            label = _LIMIT_LABELS.get(what, what)
            raise IngestError(
                "too_large", f"{context + ': ' if context else ''}{count:g} {label} exceed the limit of {cap:g}", path
            )


_LIMIT_LABELS = {"file_bytes": "bytes", "duration_s": "seconds", "joint_frames": "joint-frames"}

DEFAULT_LIMITS = Limits()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def check_file(path: str | os.PathLike, limits: Limits = DEFAULT_LIMITS) -> int:
    """Raise IngestError for anything but a regular, non-empty file within the limits; return its size.

    Reasons: ``not_found``; ``symlink_loop``; ``not_a_file`` (a folder named like a file, a FIFO, a device such
    as a link to ``/dev/zero``: never opened, since reading one blocks or never ends); ``symlink_escape`` (a
    link that leads outside ``limits.allowed_roots``); ``empty_file``; ``too_large``.
    """
    import errno
    import stat

    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise IngestError("symlink_loop", "a symbolic link loop", p) from e
        raise IngestError("not_found", "no such file", p) from e
    if not stat.S_ISREG(st.st_mode):
        m = st.st_mode
        kind = (
            "a folder"
            if stat.S_ISDIR(m)
            else "a FIFO"
            if stat.S_ISFIFO(m)
            else "a device"
            if stat.S_ISCHR(m) or stat.S_ISBLK(m)
            else "not a regular file"
        )
        raise IngestError("not_a_file", f"{kind}, not a regular file", p)
    if limits.allowed_roots:
        real = p.resolve()
        roots = [Path(r).resolve() for r in limits.allowed_roots]
        if not any(real == r or r in real.parents for r in roots):
            raise IngestError("symlink_escape", f"a symbolic link to {real}, outside the input folder(s)", p)
    size = st.st_size
    if size == 0:
        raise IngestError("empty_file", "file is empty", p)
    limits.check("file_bytes", size, p)
    return size


def safe_join(base_dir: str | os.PathLike, uri: str, source: str | os.PathLike) -> Path:
    """Resolve a relative URI inside ``base_dir``; anything that escapes it (``..``, absolute, scheme) is refused.

    Raises:
        IngestError: ``uri_escape`` naming the URI; the target is never opened.
    """
    from urllib.parse import unquote, urlparse

    parsed = urlparse(uri)
    if parsed.scheme or parsed.netloc or uri.startswith(("/", "\\")) or (len(uri) > 1 and uri[1] == ":"):
        raise IngestError("uri_escape", f"URI {uri!r} is not a relative path inside the asset's folder", source)
    base = Path(base_dir).resolve()
    target = (base / unquote(parsed.path)).resolve()
    if target != base and base not in target.parents:
        raise IngestError("uri_escape", f"URI {uri!r} points outside the asset's folder", source)
    return target


def asset_id(sha256: str, index: int = 0, count: int = 1) -> str:
    """Stable asset id: the first 16 hex digits of the file's hash, plus ``-s<k>`` when a file has several rigs."""
    return sha256[:16] if count <= 1 else f"{sha256[:16]}-s{index}"


def clip_id(asset: str, index: int) -> str:
    """Stable clip id within an asset."""
    return f"{asset}/{index:04d}"


def frame_times(start: float, end: float, fps: float) -> np.ndarray:
    """Sample times from ``start`` to ``end`` inclusive at ``fps`` (the end is included when it falls on the grid).

    A zero-length range gives one frame.
    """
    if end < start:
        raise ValueError(f"end {end} before start {start}")
    n = int(np.floor((end - start) * fps + 1e-4)) + 1  # float32 key times (glTF) sit ~1e-5 frames off the grid
    return start + np.arange(n, dtype=np.float64) / fps


def sample_grid(
    start: float, end: float, fps: float, sample_times, limits: Limits, path, joints: int = 1
) -> np.ndarray:
    """Times in seconds at which a reader samples an animation over ``[start, end]``, limits checked.

    ``sample_times`` (explicit seconds, for tests that sample at a source's key times) overrides the ``fps``
    grid; a bad one is the caller's ValueError. A grid longer than ``limits`` allows is ``too_large``, and so
    is one whose frames times the ``joints`` the reader will evaluate at each exceed ``max_joint_frames``:
    a small file with keys at 0 s and 3599 s on a thousand joints must not ask for 14 GB of matrices.
    """
    if sample_times is not None:
        ts = np.asarray(sample_times, dtype=np.float64).reshape(-1)
        if len(ts) == 0 or not np.all(np.isfinite(ts)):
            raise ValueError("sample_times must be a non-empty list of finite seconds")
    else:
        limits.check("duration_s", round(end - start, 3), path, "animation")
        n = int(np.floor((max(end, start) - start) * fps + 1e-4)) + 1
        limits.check("frames", n, path)
        limits.check("joint_frames", n * joints, path, f"{n} frames x {joints} joints")
        ts = frame_times(start, max(end, start), fps)
    limits.check("frames", len(ts), path)
    limits.check("joint_frames", len(ts) * joints, path, f"{len(ts)} frames x {joints} joints")
    return ts


#: how many read_guarded calls enclose the running code (the dispatcher's and a reader's own may nest)
_GUARDS: contextvars.ContextVar[int] = contextvars.ContextVar("read_guards", default=0)


def read_guarded(path: Path, format_name: str, read, *args, sample_times=None, extra_errors: tuple = (), **kwargs):
    """Call ``read(*args, **kwargs)`` and turn every way a hostile or malformed file can break it into one
    IngestError.

    :class:`~mobjaverse.data.InvalidData` keeps its reason; the errors malformed structures raise in parsing
    code (``TypeError``, ``KeyError``, ``IndexError``, ``ValueError``, ...) become ``parse_error``. A ValueError
    about the caller's own ``sample_times`` is the caller's mistake and passes through. The result's warnings
    are logged with the file's name, once, by the outermost guard: the dispatcher
    (:func:`mobjaverse.readers.read_file`) guards every reader, and a reader may guard its own entry point
    for direct calls.
    """
    func = getattr(read, "func", read)  # functools.partial
    logger = logging.getLogger(getattr(func, "__module__", None) or __name__)
    token = _GUARDS.set(_GUARDS.get() + 1)
    try:
        result = read(*args, **kwargs)
    except IngestError:
        raise
    except InvalidData as e:
        raise IngestError(e.reason, e.message, path) from e
    except (TypeError, AttributeError, KeyError, IndexError, ValueError, OverflowError, *extra_errors) as e:
        if isinstance(e, ValueError) and sample_times is not None and "sample_times" in str(e):
            raise
        logger.debug("unexpected error reading %s", path, exc_info=True)
        raise IngestError("parse_error", f"malformed {format_name}: {type(e).__name__}: {e}", path) from e
    finally:
        _GUARDS.reset(token)
    if _GUARDS.get() == 0:
        for w in result.warnings:
            logger.warning("%s: %s", path, w)
    return result

"""The Blender path: FBX, .blend, OBJ (and glTF/BVH with ``--engine blender``) through headless Blender.

``bpy`` is never imported here: it runs in worker processes of a separate environment (``.venv-blender``,
``make install-blender``), started by :class:`BlenderPool`. See ``docs/blender.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

from ...data import ReadResult
from ..base import DEFAULT_LIMITS, Limits
from .pool import BlenderPool, blender_python


def read_blender(
    path: str | os.PathLike,
    *,
    fps: float = 30.0,
    limits: Limits = DEFAULT_LIMITS,
    timeout_s: float = 120.0,
    memory_mb: int = 4096,
    log_dir: str | os.PathLike | None = None,
    **options,
) -> ReadResult:
    """Read one file through a one-off Blender worker (use :class:`BlenderPool` for many files).

    Raises:
        IngestError: with the reason the worker or the conversion gave (``missing_dependency`` when the
            Blender environment is absent).
    """
    if options:
        raise TypeError(f"read_blender got unknown options {sorted(options)}")
    with BlenderPool(workers=1, timeout_s=timeout_s, memory_mb=memory_mb, log_dir=log_dir) as pool:
        _, result = next(iter(pool.imap([Path(path)], fps=fps, limits=limits)))
    if isinstance(result, Exception):
        raise result
    return result


__all__ = ["read_blender", "BlenderPool", "blender_python"]

"""Readers, chosen by file extension. Each converts its format to docs/conventions.md at the boundary.

A reader is ``read(path, *, fps=30.0, limits=DEFAULT_LIMITS, **options) -> ReadResult`` and raises
:class:`~mobjaverse.readers.base.IngestError` with a reason code for anything it cannot ingest. :func:`read_file`
runs every reader under :func:`~mobjaverse.readers.base.read_guarded`, so whatever else a reader lets escape
on a malformed file (``InvalidData`` with its own reason, ``ValueError``, ``KeyError``, ...) still becomes an
IngestError with a reason code (see docs/adding-a-reader.md). Readers
are imported lazily, so a missing optional dependency (usd-core, the Blender environment) only affects
the files that need it.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
from pathlib import Path

from ..data import ReadResult
from .base import DEFAULT_LIMITS, IngestError, Limits, read_guarded

#: extension -> (engine, "module:function")
READERS: dict[str, tuple[str, str]] = {
    ".gltf": ("native", "mobjaverse.readers.gltf:read_gltf"),
    ".glb": ("native", "mobjaverse.readers.gltf:read_gltf"),
    ".bvh": ("native", "mobjaverse.readers.bvh:read_bvh"),
    ".npz": ("native", "mobjaverse.readers.mobjaverse_npz:read_npz"),
    ".usd": ("usd", "mobjaverse.readers.usd:read_usd"),
    ".usda": ("usd", "mobjaverse.readers.usd:read_usd"),
    ".usdc": ("usd", "mobjaverse.readers.usd:read_usd"),
    ".usdz": ("usd", "mobjaverse.readers.usd:read_usd"),
    ".fbx": ("native", "mobjaverse.readers.fbx:read_fbx"),
    ".dae": ("native", "mobjaverse.readers.collada:read_collada"),
    ".blend": ("blender", "mobjaverse.readers.blender:read_blender"),
    ".obj": ("blender", "mobjaverse.readers.blender:read_blender"),
}

#: extension -> the format's name in error messages
FORMAT_NAMES = {
    ".gltf": "glTF",
    ".glb": "GLB",
    ".bvh": "BVH",
    ".npz": "Mobjaverse npz",
    ".usd": "USD",
    ".usda": "USD",
    ".usdc": "USD",
    ".usdz": "USD",
    ".fbx": "FBX",
    ".dae": "Collada",
    ".blend": "Blender file",
    ".obj": "OBJ",
}

#: Formats Blender can also read, for ``--engine blender``.
BLENDER_ALSO = {".gltf", ".glb", ".bvh", ".dae", ".fbx"}

#: native readers whose optional dependency may be absent: extension -> (module that must import, extra);
#: without it the format is read through Blender, with a note in the log
NATIVE_NEEDS = {".fbx": ("ufbx", "fbx")}

log = logging.getLogger(__name__)


@functools.cache
def _native_missing(ext: str) -> bool:
    """Whether the native reader of ``ext`` lacks its dependency (checked once per process, logged once)."""
    import importlib.util

    module, extra = NATIVE_NEEDS[ext]
    if importlib.util.find_spec(module) is not None:
        return False
    log.warning(
        "%s files are read through Blender: the native reader needs %s (pip install 'mobjaverse[%s]')",
        ext,
        module,
        extra,
    )
    return True


def supported_extensions() -> set[str]:
    return set(READERS)


def engine_for(path: str | os.PathLike, engine: str = "auto") -> str:
    """Which engine reads ``path``: ``native``, ``usd`` or ``blender``."""
    ext = Path(path).suffix.lower()
    if ext not in READERS:
        raise IngestError("unsupported_format", f"no reader for {ext or 'files without an extension'}", path)
    if engine == "blender":
        if READERS[ext][0] == "blender" or ext in BLENDER_ALSO:
            return "blender"
        raise IngestError("unsupported_format", f"Blender does not read {ext}", path)
    if engine not in ("auto", "native"):
        raise ValueError(f"engine must be auto, native or blender, got {engine!r}")
    if ext in NATIVE_NEEDS and _native_missing(ext):
        return "blender"
    return READERS[ext][0]


def _load(spec: str):
    mod, fn = spec.split(":")
    return getattr(importlib.import_module(mod), fn)


def read_file(
    path: str | os.PathLike, *, fps: float = 30.0, engine: str = "auto", limits: Limits = DEFAULT_LIMITS, **options
) -> ReadResult:
    """Read one file with the reader its extension (and ``engine``) selects."""
    ext = Path(path).suffix.lower()
    eng = engine_for(path, engine)
    spec = "mobjaverse.readers.blender:read_blender" if eng == "blender" else READERS[ext][1]
    try:
        reader = _load(spec)
    except ImportError as e:
        raise IngestError("missing_dependency", f"{e}", path) from e
    path = Path(path)
    call = functools.partial(reader, path, fps=fps, limits=limits, **options)
    return read_guarded(path, FORMAT_NAMES.get(ext, ext), call, sample_times=options.get("sample_times"))


__all__ = ["READERS", "IngestError", "Limits", "DEFAULT_LIMITS", "read_file", "engine_for", "supported_extensions"]

"""References a file makes to other files, checked before a foreign importer (Blender's) follows them.

The native readers resolve every reference through :func:`mobjaverse.readers.base.safe_join` as they read.
Blender's importers open what a file names on their own, so the Blender path checks first: a glTF/GLB
buffer or image URI, or an OBJ material library or texture map, that leads outside the file's folder
refuses the file (``uri_escape``) before Blender starts on it; so does a ``.blend`` file's linked library
outside its folder (:func:`mobjaverse.readers.blend_file.check_libraries`, called by the Blender pool). What only
Blender can see (FBX external textures, the libraries Blender reports having linked) is checked after import, in
:mod:`mobjaverse.readers.blender.convert`.
"""

from __future__ import annotations

from pathlib import Path

from .base import DEFAULT_LIMITS, Limits, safe_join

#: OBJ and MTL statements that name another file (the material library, texture maps)
_OBJ_REFS = ("mtllib",)
_MTL_REFS = (
    "map_ka",
    "map_kd",
    "map_ks",
    "map_ns",
    "map_d",
    "map_bump",
    "bump",
    "disp",
    "decal",
    "refl",
    "map_pr",
    "map_pm",
    "map_ps",
    "map_ke",
    "norm",
)


def _obj_references(path: Path, limits: Limits) -> None:
    """OBJ: every ``mtllib`` and every texture its material libraries name stay inside the folder."""
    from .base import check_file

    def named(file: Path, keys) -> list[str]:
        check_file(file, limits)
        out = []
        with open(file, "rb") as f:
            for raw in f:
                words = raw.decode("utf-8", "replace").strip().split()
                if words and words[0].lower() in keys and len(words) > 1:
                    out.append(words[-1] if words[0].lower() != "mtllib" else " ".join(words[1:]))
        return out

    for lib in named(path, _OBJ_REFS):
        mtl = safe_join(path.parent, lib, path)
        if mtl.is_file():
            for tex in named(mtl, _MTL_REFS):
                safe_join(path.parent, tex.replace("\\", "/"), path)


def check_references(path: Path, limits: Limits = DEFAULT_LIMITS) -> None:
    """Raise ``uri_escape`` when a reference of ``path`` (glTF/GLB buffers and images, OBJ material libraries
    and their textures) leaves its folder."""
    if path.suffix.lower() == ".obj":
        _obj_references(path, limits)
        return
    if path.suffix.lower() not in (".gltf", ".glb"):
        return
    from .gltf_io import load_document

    doc = load_document(path, limits).json
    for kind in ("buffers", "images"):
        for item in doc.get(kind) or []:
            uri = item.get("uri")
            if isinstance(uri, str) and not uri.startswith("data:"):
                safe_join(path.parent, uri, path)


def external_uris(path: Path, limits: Limits = DEFAULT_LIMITS) -> list[str]:
    """The files a glTF/GLB document names beside itself (buffer and image URIs that are not ``data:``), each
    once, in document order; empty for other formats and for a document that does not parse (its reader then
    reports why). Nothing is checked here: a fetcher confines each URI with
    :func:`~mobjaverse.readers.base.safe_join` before following it."""
    if path.suffix.lower() not in (".gltf", ".glb"):
        return []
    from .base import IngestError
    from .gltf_io import load_document

    try:
        doc = load_document(path, limits).json
    except IngestError:
        return []
    out: dict[str, None] = {}
    for kind in ("buffers", "images"):
        for item in doc.get(kind) or []:
            uri = item.get("uri")
            if isinstance(uri, str) and not uri.startswith("data:"):
                out[uri] = None
    return list(out)


def outside(paths, folder: Path) -> list[str]:
    """Those of ``paths`` (absolute, or Blender's ``//``-relative to ``folder``) that resolve outside ``folder``."""
    base = folder.resolve()
    out = []
    for p in paths:
        if not p:
            continue
        text = str(p)
        target = (base / text[2:]) if text.startswith("//") else Path(text)
        target = (base / target) if not target.is_absolute() else target
        real = target.resolve()
        if real != base and base not in real.parents:
            out.append(text)
    return out

"""Untrusted USD layer stacks: every layer a stage would compose is checked before the stage is opened.

A USD file can pull in other files through sublayers, references, payloads (in variants too) and value
clips. An asset from the wild may point those anywhere (``/etc/...``, ``../../other_asset``, a URL). Before
:func:`pxr.Usd.Stage.Open` runs, the root layer is opened on its own with :mod:`pxr.Sdf` (which reads only
that file), every asset path it names is resolved against it, and any that leaves the asset's folder is
refused with ``uri_escape``. Layers inside the folder are checked the same way, recursively. Only then is
the stage composed, so a hostile path is never opened.
"""

from __future__ import annotations

import re
from pathlib import Path

from pxr import Ar, Sdf, Tf

from .base import IngestError

#: More layers than this in one asset's closure is refused (``too_large``).
MAX_LAYERS = 256


def _outer_file(resolved: str) -> str:
    """The file a resolved path lives in: the package itself for ``pkg.usdz[inner.usda]``."""
    while Ar.IsPackageRelativePath(resolved):
        resolved = Ar.SplitPackageRelativePathOuter(resolved)[0]
    return resolved


def _inside(base: Path, resolved: str) -> bool:
    """Whether ``resolved`` is a plain local file path inside ``base`` (after following ``..`` and links)."""
    outer = _outer_file(resolved)
    if not outer or "://" in outer or not Path(outer).is_absolute():
        return False
    target = Path(outer).resolve()
    return target == base or base in target.parents


def _asset_strings(value) -> list[str]:
    """The authored paths of an ``SdfAssetPath``, an array of them, or a string."""
    if value is None:
        return []
    if isinstance(value, Sdf.AssetPath):
        return [value.path]
    if isinstance(value, str):
        return [value]
    try:
        return [a.path if isinstance(a, Sdf.AssetPath) else str(a) for a in value]
    except TypeError:
        return []


def _clip_asset_paths(layer) -> list[str]:
    """Asset paths named by value clips (``clips`` metadata and the legacy ``clip*`` fields) anywhere in ``layer``."""
    found: list[str] = []

    def visit(path):
        if not (path.IsPrimPath() or path.IsPrimVariantSelectionPath()):
            return
        spec = layer.GetObjectAtPath(path)
        if spec is None:
            return
        if spec.HasInfo("clips"):
            for clip_set in dict(spec.GetInfo("clips")).values():
                clip_set = dict(clip_set)
                found.extend(_asset_strings(clip_set.get("assetPaths")))
                found.extend(_asset_strings(clip_set.get("manifestAssetPath")))
        for key in ("clipAssetPaths", "clipManifestAssetPath"):
            if spec.HasInfo(key):
                found.extend(_asset_strings(spec.GetInfo(key)))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return [p for p in found if p]


def pxr_message(error: Exception, limit: int = 300) -> str:
    """The useful part of a ``Tf.ErrorException``: without pxr's source location, on one line."""
    text = " ".join(str(error).split())
    text = re.sub(r"Error in '[^']*' at line \d+ in file \S+ : ", "", text)
    return text[:limit] or type(error).__name__


def _open_layer(identifier: str, source: Path):
    try:
        layer = Sdf.Layer.FindOrOpen(identifier)
    except Tf.ErrorException as e:
        raise IngestError(
            "parse_error", f"USD layer {Path(_outer_file(identifier)).name} does not parse: {pxr_message(e)}", source
        ) from e
    if layer is None:
        raise IngestError("parse_error", f"USD layer {identifier!r} could not be opened", source)
    return layer


def check_layer_stack(path: Path):
    """Open ``path``'s root layer and verify every layer it would compose stays inside its folder.

    Args:
        path: the USD file (.usd, .usda, .usdc or .usdz).

    Returns:
        The opened root ``Sdf.Layer``, to hand to ``Usd.Stage.Open``.

    Raises:
        IngestError: ``uri_escape`` naming the offending asset path and the layer that names it;
            ``parse_error`` for a layer that does not parse; ``too_large`` for more than :data:`MAX_LAYERS`.
    """
    base = path.parent.resolve()
    root = _open_layer(str(path), path)
    seen: set[str] = {root.identifier}
    todo = [root]
    while todo:
        layer = todo.pop()
        composed = [p for p in layer.GetCompositionAssetDependencies() if p]
        for asset_path, recurse in [(p, True) for p in composed] + [(p, False) for p in _clip_asset_paths(layer)]:
            resolved = layer.ComputeAbsolutePath(asset_path)
            if not _inside(base, resolved):
                where = Path(_outer_file(layer.identifier)).name
                raise IngestError(
                    "uri_escape",
                    f"layer {where} names {asset_path!r}, which resolves outside the "
                    "asset's folder; it was not opened",
                    path,
                )
            # Clip layers only supply values: their paths are checked, their own contents are not composed.
            if not recurse or resolved in seen:
                continue
            seen.add(resolved)
            if len(seen) > MAX_LAYERS:
                raise IngestError("too_large", f"more than {MAX_LAYERS} layers in the layer stack", path)
            if not Path(_outer_file(resolved)).is_file():
                continue  # a missing layer inside the folder: USD warns and composes without it
            todo.append(_open_layer(resolved, path))
    return root

"""``mobjaverse export DATASET CLIP_ID --format glb|gltf|bvh|fbx --out FILE``: one clip as a file other tools open.

glTF carries the clip's asset (skinned mesh, skin, material and embedded texture) when the dataset's asset
table holds it, so Blender and other viewers import an animated character; otherwise the skeleton alone, still
as an armature. FBX (binary 7.4, through Blender's exporter in the Blender environment) carries the same
armature, skinned mesh and one take at the clip's frame rate. BVH has no mesh.

``--units`` (:data:`UNITS`) picks the space written: ``source`` (the default) undoes the curation's
standardisation exactly, back to the ingested placement, and writes BVH lengths in the source file's own unit
(the reader's ``unit_scale``: centimetres for a centimetre BVH); ``metres`` undoes the standardisation and
writes metres; ``cm`` is ``metres`` with BVH lengths in centimetres; ``standardised`` writes the clip as stored
(unit box, root over the origin, heading +Z). glTF lengths are metres by its specification, so for glTF
``source`` and ``metres`` write the same file. :func:`clip_asset` is the shared way
from a clip to its asset on the clip's skeleton (used by retargeting and animation outputs too).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from mobjaverse_schemas import layout

from .. import cliutil
from ..data import Asset, Clip
from ..shards import ShardReader, shard_files

log = logging.getLogger(__name__)

FORMATS = ("glb", "gltf", "bvh", "fbx")
#: ``--units`` choices (``m`` is accepted for ``metres``).
UNITS = ("source", "metres", "cm", "standardised")


def in_units(clip: Clip, units: str) -> tuple[Clip, float]:
    """``clip`` in the space ``units`` names, and the factor from its lengths (metres) to the file's unit.

    Raises:
        ValueError: an unknown ``units``.
    """
    from ..rig import unstandardise

    units = "metres" if units == "m" else units
    if units not in UNITS:
        raise ValueError(f"unknown units {units!r}: choose one of {', '.join(UNITS)}")
    if units == "standardised":
        return clip, 1.0
    clip = unstandardise(clip)
    if units == "cm":
        return clip, 100.0
    if units == "source":
        scale = clip.meta.get("unit_scale")  # metres per source unit, as the reader recorded it
        if isinstance(scale, int | float) and 0 < scale < float("inf"):
            return clip, 1.0 / float(scale)
    return clip, 1.0


def clip_asset(root: str | os.PathLike, clip: Clip) -> Asset | None:
    """``clip``'s asset from ``root``'s asset table, mapped onto the clip's skeleton (remapped skin,
    standardised mesh), or None when the table is absent, lacks the asset or the asset has no mesh."""
    from ..rig import asset_for_clip

    root = Path(root)
    folders = [root, root.parent]  # a stage folder of a curated run: the assets live one level up
    for f in folders:
        if layout.table_dir(f, layout.ASSETS).is_dir() and shard_files(f, layout.ASSETS):
            try:
                asset = ShardReader(f, "assets").asset(clip.asset_id)
            except KeyError:
                continue
            if asset.mesh is None:
                return None
            try:
                return asset_for_clip(asset, clip)
            except ValueError as e:  # source_joints that do not fit the asset: keep the skeleton only
                log.warning("%s: the asset %s does not fit the clip (%s); skeleton only", root, clip.asset_id, e)
                return None
    return None


def find_clip(root: str | os.PathLike, key: str | int) -> Clip:
    """A clip by id, or by position (negative from the end) when ``key`` is an integer; errors name the folder."""
    from ..publish.layout import final_clip_table

    table = final_clip_table(root)
    reader = ShardReader(table, "clips")
    n = len(reader)
    if n == 0:
        raise ValueError(f"{root}: the clip table is empty")
    if isinstance(key, int) or str(key).lstrip("-").isdigit():
        i = int(key)
        if not -n <= i < n:
            raise IndexError(f"clip index {i} out of range: {root} has {n} clips (0 to {n - 1})")
        return reader.clip(i)
    try:
        return reader.clip(str(key))
    except KeyError:
        raise KeyError(f"no clip {key!r} in {root} ({n} clips; give an id or a position)") from None


def export_clip(
    root: str | os.PathLike,
    key: str | int,
    out: str | os.PathLike,
    fmt: str | None = None,
    units: str = "source",
    mesh: bool = True,
) -> Path:
    """Write clip ``key`` of dataset ``root`` to ``out`` as glb, gltf, bvh or fbx (``fmt`` defaults to the suffix),
    in the space ``units`` names (see :func:`in_units`). FBX goes through the Blender environment
    (:mod:`mobjaverse.writers.fbx`)."""
    out = Path(out)
    fmt = (fmt or out.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if out.suffix.lower() != f".{fmt}":
        out = out.with_name(out.name + f".{fmt}")
    if fmt != "bvh" and units == "cm":
        raise ValueError(f"{fmt} is written in metres: --units cm applies to bvh only")
    stored = find_clip(root, key)
    clip, length_scale = in_units(stored, units)
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "bvh":
        from .bvh import write_bvh

        write_bvh(clip, out, length_scale=length_scale)
        return out
    from ..publish.layout import final_clip_table

    asset = clip_asset(final_clip_table(root), clip) if mesh else None
    if fmt == "fbx":
        from .fbx import write_fbx

        write_fbx(clip, out, asset=asset)
        return out
    from .gltf import write_gltf

    write_gltf(clip, out, asset=asset)
    return out


def _export(args: argparse.Namespace) -> int:
    from .fbx import FbxExportError

    with cliutil.local_dataset(args.dataset) as dataset:
        try:
            path = export_clip(dataset, args.clip, args.out, args.format, args.units, mesh=not args.no_mesh)
        except FbxExportError as e:
            raise cliutil.UserError(str(e)) from None
    sys.stdout.write(f"wrote {path}\n")
    return 0


def register(sub) -> None:
    p = sub.add_parser("export", help="write one clip as glTF/GLB or FBX (with its skinned mesh) or BVH")
    p.add_argument("dataset", help="dataset folder or URL (an ingest or curated folder)")
    p.add_argument("clip", help="clip id, or position in the clip table (negative counts from the end)")
    p.add_argument("--format", choices=FORMATS, default=None, help="file format (default: from --out's suffix)")
    p.add_argument("--out", required=True, help="output file")
    p.add_argument(
        "--units",
        choices=[*UNITS, "m"],
        default="source",
        help="source: the ingested placement, BVH in the source's length unit (default); metres; cm (BVH); "
        "standardised: as stored (unit box, root over the origin)",
    )
    p.add_argument("--no-mesh", action="store_true", help="glTF: the skeleton only, even when the asset has a mesh")
    cliutil.add_verbosity(p)
    p.set_defaults(func=_export)

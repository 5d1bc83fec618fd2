"""``mobjaverse export DATASET CLIP_ID --format glb|gltf|bvh --out FILE``: one clip as a file other tools open.

glTF carries the clip's asset (skinned mesh, skin, material and embedded texture) when the dataset's asset
table holds it, so Blender and other viewers import an animated character; otherwise the skeleton alone, still
as an armature. BVH has no mesh; ``--units`` picks metres or centimetres. :func:`clip_asset` is the shared way
from a clip to its asset on the clip's skeleton (used by retargeting and animation outputs too).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from .. import cliutil
from ..data import Asset, Clip
from ..shards import ShardReader, shard_files

log = logging.getLogger(__name__)

FORMATS = ("glb", "gltf", "bvh")


def clip_asset(root: str | os.PathLike, clip: Clip) -> Asset | None:
    """``clip``'s asset from ``root``'s asset table, mapped onto the clip's skeleton (remapped skin,
    standardised mesh), or None when the table is absent, lacks the asset or the asset has no mesh."""
    from ..rig import asset_for_clip

    root = Path(root)
    folders = [root, root.parent]  # a stage folder of a curated run: the assets live one level up
    for f in folders:
        if (f / "assets").is_dir() and shard_files(f, "assets"):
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
    units: str = "m",
    mesh: bool = True,
) -> Path:
    """Write clip ``key`` of dataset ``root`` to ``out`` as glb, gltf or bvh (``fmt`` defaults to the suffix)."""
    out = Path(out)
    fmt = (fmt or out.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}: choose one of {', '.join(FORMATS)}")
    if out.suffix.lower() != f".{fmt}":
        out = out.with_name(out.name + f".{fmt}")
    if fmt != "bvh" and units != "m":
        raise ValueError("glTF lengths are metres by its specification: --units applies to bvh only")
    clip = find_clip(root, key)
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "bvh":
        from .bvh import write_bvh

        write_bvh(clip, out, units=units)
        return out
    from ..publish.layout import final_clip_table
    from .gltf import write_gltf

    asset = clip_asset(final_clip_table(root), clip) if mesh else None
    write_gltf(clip, out, asset=asset)
    return out


def _export(args: argparse.Namespace) -> int:
    with cliutil.local_dataset(args.dataset) as dataset:
        path = export_clip(dataset, args.clip, args.out, args.format, args.units, mesh=not args.no_mesh)
    sys.stdout.write(f"wrote {path}\n")
    return 0


def register(sub) -> None:
    p = sub.add_parser("export", help="write one clip as glTF/GLB (with its skinned mesh) or BVH")
    p.add_argument("dataset", help="dataset folder or URL (an ingest or curated folder)")
    p.add_argument("clip", help="clip id, or position in the clip table (negative counts from the end)")
    p.add_argument("--format", choices=FORMATS, default=None, help="file format (default: from --out's suffix)")
    p.add_argument("--out", required=True, help="output file")
    p.add_argument("--units", choices=["m", "cm"], default="m", help="BVH length unit (glTF is always metres)")
    p.add_argument("--no-mesh", action="store_true", help="glTF: the skeleton only, even when the asset has a mesh")
    cliutil.add_verbosity(p)
    p.set_defaults(func=_export)

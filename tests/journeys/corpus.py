"""The journeys' generated corpus: a few rigged, skinned, animated source files that a base install reads, a
truncated file and a file whose name is not UTF-8, as users' folders hold them.

Every glTF carries an embedded texture of one saturated colour, :data:`TEXTURE_RGB`, so that a screenshot of a page
that draws any of them can be searched for that colour (an untextured mesh is drawn grey or white).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

from mobjaverse import synthetic
from mobjaverse.data import Asset, Mesh, TextureRef
from mobjaverse.writers.bvh import write_bvh
from mobjaverse.writers.gltf import write_gltf

#: The generated textures' colour: a magenta no shading of a grey mesh and no background can produce.
TEXTURE_RGB = (225, 30, 200)
#: (file name, joints, frames) of each generated glTF rig; distinct joint counts give distinct topologies.
GLTF_PLAN = [
    ("gen_rig_a.glb", 9, 40),
    ("gen_rig_b.glb", 13, 48),
    ("gen_rig_c.gltf", 17, 36),
    ("gen_rig_d.glb", 24, 40),
]
#: (file name, joints, frames) of each generated BVH.
BVH_PLAN = [("gen_mocap_a.bvh", 11, 45), ("gen_mocap_b.bvh", 19, 40)]
#: A GLB cut short: one failure row (``truncated``), never a stopped batch.
BROKEN = "gen_broken.glb"
#: A valid BVH whose file name is the Latin-1 bytes of "café": not UTF-8, so Python sees it surrogate-escaped.
ODD_NAME = os.fsdecode(b"gen_caf\xe9.bvh")


def solid_png(rgb: tuple[int, int, int], size: int = 8, checker: int = 0) -> bytes:
    """A ``size`` x ``size`` RGB PNG of one colour (standard library only), with an 8-pixel checker darker by
    ``checker`` levels."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    dark = bytes(max(0, c - checker) for c in rgb)
    rows = [b"\0" + b"".join(dark if (x // 8 + y // 8) % 2 else bytes(rgb) for x in range(size)) for y in range(size)]
    ihdr = struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"".join(rows))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def textured_asset(clip) -> Asset:
    """The generated tube mesh of ``clip`` with UVs in [0, 1] and a :data:`TEXTURE_RGB` texture: 64 pixels square
    with a faint checker, so that the curation's texture binder judges it good and keeps it."""
    a = synthetic.make_asset(clip)
    v = a.mesh.vertices
    lo, hi = v.min(0), v.max(0)
    uvs = ((v[:, :2] - lo[:2]) / np.maximum(hi[:2] - lo[:2], 1e-6)).astype(np.float32)
    tex = TextureRef(data=solid_png(TEXTURE_RGB, size=64, checker=16), mime="image/png", name="albedo")
    return Asset(a.asset_id, a.skeleton, a.provenance, Mesh(v, a.mesh.faces, uvs, (tex,)), a.skin)


def write_corpus(folder: Path, seed: int = 11) -> list[Path]:
    """Write the generated source files into ``folder``; return their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, (name, joints, frames) in enumerate(GLTF_PLAN):
        clip = synthetic.make_clip(i, num_joints=joints, num_frames=frames, seed=seed)
        out.append(write_gltf(clip, folder / name, asset=textured_asset(clip)))
    for i, (name, joints, frames) in enumerate(BVH_PLAN, start=len(GLTF_PLAN)):
        clip = synthetic.make_clip(i, num_joints=joints, num_frames=frames, seed=seed, skinned=False)
        write_bvh(clip, folder / name)
        out.append(folder / name)
    glb = out[0].read_bytes()
    (folder / BROKEN).write_bytes(glb[: len(glb) // 3])
    clip = synthetic.make_clip(len(out), num_joints=7, num_frames=30, seed=seed, skinned=False)
    write_bvh(clip, folder / ODD_NAME)
    return [*out, folder / BROKEN, folder / ODD_NAME]

"""From a curated clip back to its ingested asset: the asset's mesh and skin as the clip's skeleton sees them.

Curation stages that remove joints keep ``clip.meta["source_joints"]`` (for each kept joint, its index in
the ingested skeleton, the asset's); :func:`remap_skin` moves the asset's skin onto the curated skeleton
(weights of removed joints go to the nearest kept ancestor, the Mobjaverse authors' rule) and
:func:`asset_for_clip` also applies the clip's standardisation (``meta["standardise"]``, a similarity
``x' = s R x + t``) to the mesh, and :func:`unstandardise` undoes it on a clip. The exporters
(:mod:`mobjaverse.writers`) and the curation stages use them.

A similarity acts on the representation as: rest positions ``p' = s R p + t``, rest orientations ``m' = R m``,
local rotations unchanged, elastic offsets ``o' = s o`` (they live in each joint's rest frame, which turns
with ``R``).
"""

from __future__ import annotations

import numpy as np

from . import quat
from .data import Asset, Clip, Mesh, Motion, Skeleton, Skin


def source_joints(clip: Clip) -> np.ndarray:
    """``(J,)`` index in the ingested skeleton of each joint of ``clip`` (identity when never edited)."""
    src = clip.meta.get("source_joints")
    if src is None:
        return np.arange(clip.skeleton.num_joints)
    src = np.asarray(src, dtype=np.int64)
    if src.shape != (clip.skeleton.num_joints,):
        raise ValueError(
            f"{clip.clip_id}: source_joints has {src.shape} entries for {clip.skeleton.num_joints} joints"
        )
    return src


def similarity_points(x: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``s R x + t`` for points ``(..., 3)``."""
    return scale * quat.rotate(np.asarray(rotation, np.float64), np.asarray(x, np.float64)) + np.asarray(translation)


def nearest_kept_ancestor(parents: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """For every joint of a skeleton, the position in ``kept`` of itself or its nearest kept ancestor.

    Joints with no kept ancestor (above a new root) map to 0, the new root.
    """
    parents = np.asarray(parents)
    new_of = -np.ones(len(parents), dtype=np.int64)
    new_of[np.asarray(kept, dtype=np.int64)] = np.arange(len(kept))
    target = np.zeros(len(parents), dtype=np.int64)
    for j in range(len(parents)):  # topologically sorted: a parent's target is known first
        if new_of[j] >= 0:
            target[j] = new_of[j]
        elif parents[j] >= 0:
            target[j] = target[parents[j]]
    return target


def remap_skin(asset: Asset, clip: Clip) -> Skin | None:
    """The asset's skin expressed over the curated clip's joints (None when the asset has no skin).

    Each influence on a removed joint moves to its nearest kept ancestor; influences that land on the
    same joint are summed.
    """
    if asset.skin is None:
        return None
    src = source_joints(clip)
    if src.size and src.max() >= asset.skeleton.num_joints:
        raise ValueError(
            f"{clip.clip_id}: source_joints name joint {src.max()} but asset {asset.asset_id} has "
            f"{asset.skeleton.num_joints}"
        )
    target = nearest_kept_ancestor(asset.skeleton.parents, src)
    jj = target[asset.skin.joints]
    ww = np.array(asset.skin.weights, dtype=np.float32)
    k = jj.shape[1]
    for a in range(1, k):
        for b in range(a):
            same = (jj[:, a] == jj[:, b]) & (ww[:, a] > 0)
            ww[same, b] += ww[same, a]
            ww[same, a] = 0
    return Skin(jj.astype(np.int32), ww, clip.skeleton.num_joints)


def asset_for_clip(asset: Asset, clip: Clip) -> Asset:
    """The asset as the curated clip sees it: its skeleton, the remapped skin, the standardised mesh."""
    mesh = asset.mesh
    std = clip.meta.get("standardise")
    if mesh is not None and std is not None:
        v = similarity_points(mesh.vertices, std["scale"], np.asarray(std["rotation"]), np.asarray(std["translation"]))
        mesh = Mesh(v, mesh.faces, mesh.uvs, mesh.textures)
    return Asset(asset.asset_id, clip.skeleton, asset.provenance, mesh, remap_skin(asset, clip), dict(asset.meta))


def similarity_clip(clip: Clip, scale: float, rotation: np.ndarray, translation: np.ndarray) -> Clip:
    """The clip moved by ``x' = s R x + t``: every joint's world motion is mapped by the same similarity."""
    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale}")
    rot = np.asarray(rotation, np.float64)
    s = clip.skeleton
    rest_pos = similarity_points(s.rest_positions, scale, rot, translation)
    rest_rot = quat.normalize(quat.mul(np.broadcast_to(rot, s.rest_rotations.shape), s.rest_rotations))
    skel = Skeleton(s.parents, rest_rot, rest_pos, s.joint_names)
    motion = Motion(clip.motion.fps, clip.motion.rotations, clip.motion.offsets * np.float32(scale))
    return clip.replace(skeleton=skel, motion=motion)


def inverse_similarity(scale: float, rotation: np.ndarray, translation: np.ndarray):
    """``(s, R, t)`` of the inverse map ``x = s⁻¹ R⁻¹ (x' − t)``."""
    inv_r = quat.conj(np.asarray(rotation, np.float64))
    return 1.0 / scale, inv_r, -quat.rotate(inv_r, np.asarray(translation, np.float64)) / scale


def unstandardise(clip: Clip) -> Clip:
    """Undo the curation's standardisation (``meta["standardise"]``) on a clip: back to the ingested placement
    and metres (a clip never standardised comes back unchanged)."""
    std = clip.meta.get("standardise")
    if std is None:
        return clip
    s, r, t = inverse_similarity(std["scale"], np.asarray(std["rotation"]), np.asarray(std["translation"]))
    out = similarity_clip(clip, s, r, t)
    return out.replace(meta={k: v for k, v in out.meta.items() if k != "standardise"})

"""Skeleton edits shared by the stages, and the way back from a curated clip to its ingested asset.

Stages that remove joints keep ``clip.meta["source_joints"]``: for each kept joint, its index in the
ingested skeleton (the asset's). :func:`remap_skin` uses it to move an asset's skin onto a curated clip's
skeleton (weights of removed joints go to the nearest kept ancestor, the Mobjaverse authors' rule), and
:func:`asset_for_clip` also applies the clip's standardisation to the mesh.

A similarity ``x' = s R x + t`` (scale ``s``, rotation quaternion ``R``, translation ``t``) acts on the
representation as: rest positions ``p' = s R p + t``, rest orientations ``m' = R m``, local rotations
unchanged, elastic offsets ``o' = s o`` (they live in each joint's rest frame, which turns with ``R``).
"""

from __future__ import annotations

import numpy as np

from mobjaverse import quat
from mobjaverse.data import Asset, Clip, Mesh, Motion, Skeleton, Skin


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


def subset_clip(clip: Clip, keep: np.ndarray, root_rotations: np.ndarray | None = None,
                root_offsets: np.ndarray | None = None) -> Clip:  # fmt: skip
    """The clip restricted to joints ``keep`` (sorted; ``keep[0]`` becomes the root).

    The motion of kept joints is copied; a new root's motion may be given (``(T, 4)``, ``(T, 3)``) when
    the joints above it were folded into it. ``source_joints`` in meta is composed.
    """
    keep = np.asarray(keep, dtype=np.int64)
    if np.any(np.diff(keep) <= 0):
        raise ValueError("keep must be sorted and unique")
    r = np.array(clip.motion.rotations[:, keep])
    o = np.array(clip.motion.offsets[:, keep])
    if root_rotations is not None:
        r[:, 0] = root_rotations
    if root_offsets is not None:
        o[:, 0] = root_offsets
    skel = clip.skeleton.subset(keep)
    return clip.replace(skeleton=skel, motion=Motion(clip.motion.fps, r, o),
                        joint_skin_weight=clip.joint_skin_weight[keep],
                        meta_update={"source_joints": source_joints(clip)[keep].tolist()})  # fmt: skip


def similarity_points(x: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``s R x + t`` for points ``(..., 3)``."""
    return scale * quat.rotate(np.asarray(rotation, np.float64), np.asarray(x, np.float64)) + np.asarray(translation)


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
        raise ValueError(f"{clip.clip_id}: source_joints name joint {src.max()} but asset {asset.asset_id} has "
                         f"{asset.skeleton.num_joints}")  # fmt: skip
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

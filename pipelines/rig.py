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

from mobjaverse.data import Clip, Motion
from mobjaverse.rig import (
    asset_for_clip,
    inverse_similarity,
    nearest_kept_ancestor,
    remap_skin,
    similarity_clip,
    similarity_points,
    source_joints,
)

__all__ = [
    "asset_for_clip",
    "inverse_similarity",
    "nearest_kept_ancestor",
    "remap_skin",
    "similarity_clip",
    "similarity_points",
    "source_joints",
    "subset_clip",
]


def subset_clip(
    clip: Clip, keep: np.ndarray, root_rotations: np.ndarray | None = None, root_offsets: np.ndarray | None = None
) -> Clip:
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
    return clip.replace(
        skeleton=skel,
        motion=Motion(clip.motion.fps, r, o),
        joint_skin_weight=clip.joint_skin_weight[keep],
        meta_update={"source_joints": source_joints(clip)[keep].tolist()},
    )

"""Static-frame merging (the paper's Sec. 3.1, step 2): runs of frames with negligible motion become one.

A frame is kept when, compared with the last kept frame, some joint moved more than ``pos_tol`` times the
rest skeleton's extent or turned more than ``rot_tol`` radians (world orientation, which matters for the
skin of leaf joints). Comparing with the last *kept* frame, not the previous one, means a slow drift is
kept once it adds up. A static run therefore collapses to its first frame; moving frames are all kept.

The kept source frames go to ``meta["source_frames"]`` (composed with any earlier selection), so the
clip is no longer uniformly sampled where frames were merged, and the original timing can be recovered.
A clip with fewer than ``min_frames`` kept frames, or whose joints neither leave a ball of ``min_range``
times the extent nor turn more than ``min_rotation`` radians from their first-frame orientation (a rigid
part spinning in place is motion), is dropped as ``static_motion``.

Reason codes: ``merged_static_frames`` (change; metrics ``frames_in``, ``frames_out``), ``static_motion``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse import quat
from mobjaverse.data import Clip, Motion

from ..base import Drop, Transform


def moving_frames(rot: np.ndarray, pos: np.ndarray, pos_tol: float, rot_tol: float, window: int = 32) -> np.ndarray:
    """Indices of the frames to keep (greedy against the last kept frame, vectorised over a look-ahead window).

    Args:
        rot: ``(T, J, 4)`` world orientations (unit).
        pos: ``(T, J, 3)`` world positions, already divided by the skeleton's extent.
    """
    t_total = len(pos)
    cos_tol = np.cos(rot_tol / 2)  # quat.angle_between(a, b) > rot_tol  <=>  |<a, b>| < cos_tol, unit a and b
    # Frame t moved away from frame t-1: when t-1 was kept, that alone decides (the common, moving case).
    step = np.zeros(t_total, bool)
    if t_total > 1:
        d = np.linalg.norm(pos[1:] - pos[:-1], axis=-1).max(axis=-1)
        c = np.abs(np.sum(rot[1:] * rot[:-1], axis=-1)).min(axis=-1)
        step[1:] = (d > pos_tol) | (c < cos_tol)
    keep = [0]
    k = 0
    start = 1
    while start < t_total:
        if k == start - 1 and step[start]:
            k = start
            keep.append(k)
            start += 1
            continue
        stop = min(t_total, start + window)
        d = np.linalg.norm(pos[start:stop] - pos[k], axis=-1).max(axis=-1)  # (W,)
        c = np.abs(np.einsum("wjc,jc->wj", rot[start:stop], rot[k])).min(axis=-1)  # (W,)
        moved = np.nonzero((d > pos_tol) | (c < cos_tol))[0]
        if len(moved):
            k = start + int(moved[0])
            keep.append(k)
            start = k + 1
        else:
            start = stop
    return np.asarray(keep, dtype=np.int64)


@dataclass
class MergeStaticFrames(Transform):
    """Collapse runs of negligible motion to one frame; drop clips left with too little motion.

    Attributes:
        pos_tol: joint displacement, as a fraction of the rest skeleton's extent, that counts as motion.
        rot_tol: world rotation in radians that counts as motion.
        min_frames: fewer kept frames than this is ``static_motion``.
        min_range: largest joint excursion over the clip (fraction of extent) below which, with no turn above
            ``min_rotation`` (radians) either, the clip is ``static_motion``.
    """

    name = "merge_static_frames"
    pos_tol: float = 2e-3
    rot_tol: float = 2e-3
    min_frames: int = 4
    min_range: float = 0.01
    min_rotation: float = 0.05

    def transform(self, clip: Clip):
        m_star, p_star = clip.world()
        pos = p_star / clip.skeleton.extent()
        t = clip.motion.num_frames
        excursion = float(np.linalg.norm(pos - pos[:1], axis=-1).max()) if t > 1 else 0.0
        turn = quat.max_angle_between(m_star, m_star[:1]) if t > 1 else 0.0
        keep = moving_frames(m_star, pos, self.pos_tol, self.rot_tol)
        metrics = {"frames_in": t, "frames_out": len(keep), "excursion": excursion, "turn": turn}
        if len(keep) < self.min_frames or (excursion < self.min_range and turn < self.min_rotation):
            raise Drop(
                "static_motion",
                f"{len(keep)} of {t} frames move; largest excursion {excursion:.3g} of the "
                f"skeleton's extent, largest turn {turn:.3g} rad",
                metrics,
            )
        prev = clip.meta.get("source_frames")
        src = np.arange(t) if prev is None else np.asarray(prev, dtype=np.int64)
        if len(keep) == t:
            if prev is None:
                return clip.replace(meta_update={"source_frames": src.astype(np.int32)}), None
            return clip
        motion = Motion(clip.motion.fps, clip.motion.rotations[keep], clip.motion.offsets[keep])
        out = clip.replace(motion=motion, meta_update={"source_frames": src[keep].astype(np.int32)})
        return out, "merged_static_frames", f"kept {len(keep)} of {t} frames", metrics

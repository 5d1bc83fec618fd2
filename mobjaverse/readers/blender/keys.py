"""Between keys, rotations move as the source format says, not as Blender's F-curves happen to (main process).

Blender evaluates a quaternion F-curve component by component (and an Euler one angle by angle), where glTF
specifies slerp for LINEAR rotation samplers and the native BVH reader slerps between frames. The worker
therefore evaluates every rig twice: on the output grid, and at the union of its rotation key frames, with a
mask of which joint has a key where and whether the segment after it is LINEAR (``extract.key_table``).
Here each joint's rotation on a LINEAR segment is replaced by the slerp of its two key rotations.

Why this is exact: a joint's local rotation ``r`` is its Blender pose-basis rotation between constant
rotations (the bone's re-orientation, the parent's), ``r = A q B``; left and right multiplication by unit
quaternions is an isometry of the 3-sphere, so ``slerp(A q0 B, A q1 B, u) = A slerp(q0, q1, u) B``, and slerp
between the key values of ``r`` is the source's slerp between its own key values. CONSTANT (glTF STEP) keys
Blender already holds exactly; other segments (Bezier) are left as Blender evaluates them.
"""

from __future__ import annotations

import numpy as np

from ... import quat

KEY_LINEAR = 1  # extract.KEY_LINEAR


def slerp_between_keys(
    r: np.ndarray, frames: np.ndarray, key_r: np.ndarray, key_frames: np.ndarray, key_mask: np.ndarray
) -> int:
    """Replace ``r (T, J, 4)`` at scene ``frames (T,)`` by slerp of ``key_r (K, J, 4)`` on LINEAR segments.

    ``key_mask (K, J)``: 0 where joint ``j`` has no rotation key at ``key_frames[k]``, 1 where it has one
    followed by a LINEAR segment, 2 for any other key. Modifies ``r`` in place; returns how many joint
    samples were replaced.
    """
    changed = 0
    for j in np.nonzero((key_mask > 0).sum(0) >= 2)[0]:
        idx = np.nonzero(key_mask[:, j])[0]
        kf = key_frames[idx]
        seg = np.searchsorted(kf, frames, side="right") - 1
        inside = (seg >= 0) & (seg < len(idx) - 1)
        seg_c = np.clip(seg, 0, len(idx) - 2)
        linear = inside & (key_mask[idx[seg_c], j] == KEY_LINEAR)
        if not linear.any():
            continue
        s = seg_c[linear]
        u = (frames[linear] - kf[s]) / (kf[s + 1] - kf[s])
        r[linear, j] = quat.slerp(key_r[idx[s], j], key_r[idx[s + 1], j], u)
        changed += int(linear.sum())
    return changed

"""Pseudo-root collapse (the paper's Sec. 3.1, step 2): redundant nodes above the real root go.

Exporters put chains above the joint that matters: the armature object, "Root" or "Scene" nodes. Such a
node has one child, no skin weight and a transform that is constant over the clip. Starting at the root,
the stage walks down while the current joint is such a node and makes the first joint that fails the test
the new root.

The fold keeps every kept joint's world motion exactly: rest poses are global (model space) and stay as
they are, descendants of the new root keep their local motion, and the new root gets the local motion
that reproduces its old world motion, ``r' = m⁻¹ m*`` and ``o' = m⁻¹ (p* − p)`` (IK of a root). The
removed chain's constant transforms are thereby composed into the new root's motion.

With ``interior`` (default on, skinned clips only), unskinned joints with exactly one child inside the
tree go too, whatever their motion: the Mobjaverse authors' trimming "collapses unskinned single-child
chains" (the IK control a foot hangs from, a twist helper). The kept joints' local motion is then refit by
analytic IK from their unchanged world motion (:func:`refit`), so their FK is exact again; the removed joint's
motion ends up in its child's rotation and elastic offset. Clips without skin keep interior joints (every
joint of a BVH is unskinned).

Reason codes: ``collapsed_pseudo_roots``, ``collapsed_unskinned_chains`` (changes, joined with ``+`` when both;
metrics ``removed``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse import kinematics, quat
from mobjaverse.data import Clip, Motion
from mobjaverse.topology import children_lists

from ..base import Transform
from ..rig import subset_clip
from .prune import constant_joints


def pseudo_root_chain(
    clip: Clip, weight_epsilon: float, rot_tol: float, pos_tol: float, min_joints: int = 2
) -> list[int]:
    """Joints from the root down that are pseudo-roots (the chain to fold), possibly empty."""
    kids = children_lists(clip.skeleton.parents)
    w = clip.joint_skin_weight
    chain: list[int] = []
    j = 0
    # constancy is per joint and costs a pass over every frame: tested only for the joints the walk reaches
    while (
        len(kids[j]) == 1
        and w[j] <= weight_epsilon
        and clip.skeleton.num_joints - len(chain) - 1 >= min_joints
        and constant_joints(clip, rot_tol, pos_tol, joints=[j])[0]
    ):
        chain.append(j)
        j = kids[j][0]
    return chain


def fold_into(clip: Clip, new_root: int) -> Clip:
    """Make ``new_root`` the root, dropping its ancestors (every other joint must descend from it)."""
    m_star, p_star = clip.world()  # (T, J, 4), (T, J, 3) float64
    m = clip.skeleton.rest_rotations[new_root].astype(np.float64)
    p = clip.skeleton.rest_positions[new_root].astype(np.float64)
    r = quat.mul(quat.conj(m), m_star[:, new_root])
    o = quat.rotate(quat.conj(m), p_star[:, new_root] - p)
    keep = np.arange(new_root, clip.skeleton.num_joints)
    return subset_clip(clip, keep, root_rotations=quat.normalize(r), root_offsets=o)


def refit(clip: Clip, keep: np.ndarray) -> Clip:
    """Keep joints ``keep`` (sorted; every other kept joint descends from ``keep[0]``), refitting their local
    motion by IK so that their world motion is unchanged."""
    m_star, p_star = clip.world()
    out = subset_clip(clip, keep)
    s = out.skeleton
    r, o = kinematics.inverse(s.parents, s.rest_rotations, s.rest_positions, m_star[:, keep], p_star[:, keep])
    return out.replace(motion=Motion(clip.motion.fps, quat.normalize(r), o))


@dataclass
class CollapsePseudoRoots(Transform):
    """Fold chains of constant, unskinned, single-child nodes above the root into the first joint that matters.

    Attributes:
        weight_epsilon: total skin weight at or below this counts as none.
        rot_tol: radians; a local rotation within this of frame 0 over the clip is constant.
        pos_tol: fraction of the skeleton's extent; the same for offsets.
        min_joints: never fold below this many joints.
        interior: also collapse unskinned single-child joints inside the tree (skinned clips only).
    """

    name = "collapse_pseudo_roots"
    weight_epsilon: float = 1e-4
    rot_tol: float = 1e-4
    pos_tol: float = 1e-5
    min_joints: int = 2
    interior: bool = True

    def transform(self, clip: Clip):
        j = clip.skeleton.num_joints
        chain = pseudo_root_chain(clip, self.weight_epsilon, self.rot_tol, self.pos_tol, self.min_joints)
        inner: list[int] = []
        if self.interior and clip.has_skin:
            kids = children_lists(clip.skeleton.parents)
            w = clip.joint_skin_weight
            for k in range(len(chain) + 1, j):  # the new root (index len(chain)) stays
                if len(kids[k]) == 1 and w[k] <= self.weight_epsilon and j - len(chain) - len(inner) > self.min_joints:
                    inner.append(k)
        if not chain and not inner:
            return clip
        reasons, parts = [], []
        if chain:
            # Joints below the new root descend from it, so have larger indices: those before it are the chain.
            new_root = children_lists(clip.skeleton.parents)[chain[-1]][0]
            assert new_root == len(chain), (new_root, chain)
            reasons.append("collapsed_pseudo_roots")
            parts.append(f"folded {len(chain)} pseudo-root joint(s) into joint {new_root}")
        if inner:
            reasons.append("collapsed_unskinned_chains")
            parts.append(f"removed {len(inner)} unskinned single-child joint(s) {inner}")
        keep = np.setdiff1d(np.arange(len(chain), j), inner)
        out = fold_into(clip, len(chain)) if not inner else refit(clip, keep)
        return out, "+".join(reasons), "; ".join(parts), {"removed": len(chain) + len(inner), "num_joints": j}

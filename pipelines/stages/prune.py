"""Zero-weight leaf pruning (the paper's Sec. 3.1, step 2): leaves that deform nothing go, repeatedly.

Removing leaves again and again until every leaf carries skin weight removes exactly the joints whose
whole subtree has zero total weight (end sites, IK targets, control bones), which is the Mobjaverse
authors' rule. Only whole subtrees go, so every kept joint keeps its parent and its motion, and its world
motion is unchanged.

Clips without any skin (BVH, skeleton-only files, rigid object hierarchies) would lose every joint under
that rule; ``no_skin`` chooses what happens to them:

* ``keep_all`` (default): unchanged.
* ``prune_end_sites_only``: remove leaves whose local motion is constant over the clip (a BVH end site
  has no channels), in one pass, not repeatedly. Such a leaf is a fixed marker at a bone tip; choose
  this when tips are not wanted as joints.
* ``drop``: drop the clip (reason ``no_skin``).

Reason codes: ``pruned_zero_weight_leaves`` / ``pruned_end_sites`` (changes), ``too_few_joints`` (what
would be left is below ``min_joints``), ``no_skin``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse.data import Clip
from mobjaverse.topology import children_lists, subtree_sums

from ..base import Drop, Transform
from ..rig import subset_clip

POLICIES = ("keep_all", "prune_end_sites_only", "drop")


def subtree_weight(parents: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``(J,)`` total skin weight of each joint's subtree (itself included)."""
    return subtree_sums(parents, np.asarray(weight, dtype=np.float64))


def constant_joints(clip: Clip, rot_tol: float, pos_tol: float, joints=None) -> np.ndarray:
    """``(J,)`` bool: the joint's local rotation and offset stay within tolerance of frame 0 (``joints``: only
    those, in that order; each joint's verdict is computed from its own values alone either way)."""
    r, o = clip.motion.rotations, clip.motion.offsets
    if joints is not None:
        r, o = r[:, joints], o[:, joints]
    # angle(r_t, r_0) <= rot_tol  <=>  |<r_t, r_0>| / (|r_t| |r_0|) >= cos(rot_tol / 2); no arccos per frame
    dot = np.abs(np.einsum("tjc,jc->tj", r, r[0], dtype=np.float64))
    norms = np.sqrt(
        np.einsum("tjc,tjc->tj", r, r, dtype=np.float64) * np.einsum("jc,jc->j", r[0], r[0], dtype=np.float64)
    )
    cos_min = (dot / np.maximum(norms, 1e-300)).min(axis=0)
    d = o - o[:1]
    dis2 = np.einsum("tjc,tjc->tj", d, d, dtype=np.float64).max(axis=0)
    return (cos_min >= np.cos(min(rot_tol, np.pi) / 2)) & (dis2 <= (pos_tol * clip.skeleton.extent()) ** 2)


def prune_leaves(parents: np.ndarray, removable: np.ndarray) -> np.ndarray:
    """Sorted indices kept after removing, repeatedly, leaves flagged ``removable`` (the root stays)."""
    removable = np.asarray(removable, bool)
    alive_kids = np.array([len(k) for k in children_lists(parents)])
    gone = np.zeros(len(parents), bool)
    for j in range(len(parents) - 1, 0, -1):  # a child is decided before its parent
        if alive_kids[j] == 0 and removable[j]:
            gone[j] = True
            alive_kids[parents[j]] -= 1
    return np.nonzero(~gone)[0]


@dataclass
class PruneZeroWeightLeaves(Transform):
    """Remove leaves with zero total skin weight, repeatedly.

    Attributes:
        weight_epsilon: a joint's total skin weight at or below this counts as zero.
        no_skin: policy for clips without skin, one of ``keep_all``, ``prune_end_sites_only``, ``drop``.
        min_joints: drop the clip (``too_few_joints``) rather than keep fewer joints than this.
        rot_tol, pos_tol: what "constant" means for ``prune_end_sites_only`` (radians; fraction of extent).
    """

    name = "prune_zero_weight_leaves"
    weight_epsilon: float = 1e-4
    no_skin: str = "keep_all"
    min_joints: int = 2
    rot_tol: float = 1e-4
    pos_tol: float = 1e-5

    def __post_init__(self):
        super().__post_init__()
        if self.no_skin not in POLICIES:
            raise ValueError(f"{self.name}: no_skin must be one of {POLICIES}, got {self.no_skin!r}")

    def transform(self, clip: Clip):
        parents = clip.skeleton.parents
        j = clip.skeleton.num_joints
        if clip.has_skin:
            removable = subtree_weight(parents, clip.joint_skin_weight) <= self.weight_epsilon
            reason = "pruned_zero_weight_leaves"
        elif self.no_skin == "keep_all":
            return clip
        elif self.no_skin == "drop":
            raise Drop("no_skin", "clip has no skin weights (policy no_skin=drop)")
        else:
            leaf = np.array([len(k) == 0 for k in children_lists(parents)])
            leaf[0] = False
            keep = np.nonzero(~(leaf & constant_joints(clip, self.rot_tol, self.pos_tol)))[0]
            reason = "pruned_end_sites"
        if clip.has_skin:
            keep = prune_leaves(parents, removable)
        if len(keep) == j:
            return clip
        if len(keep) < self.min_joints:
            raise Drop(
                "too_few_joints",
                f"only {len(keep)} of {j} joints carry skin weight",
                {"num_joints": j, "kept": len(keep)},
            )
        out = subset_clip(clip, keep)
        return out, reason, f"removed {j - len(keep)} of {j} joints", {"removed": j - len(keep), "num_joints": j}

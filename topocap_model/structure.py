"""Per-joint structural descriptors and normalisation of a padded batch (nothing depends on joint index or name).

Structural role of a joint: depth, number of children, subtree size, height (distance to its deepest leaf)
and whether it is a leaf. These depend on the tree alone, so two isomorphic skeletons give the same roles
whatever their joint order. Computed on ``(B, J)`` parents with loops whose length is the tree depth.

Normalisation (documented in docs/topocap.md): every clip is expressed relative to its rest root position
and divided by its rest skeleton's extent (the largest side of the bounding box of the real rest joints), so
rigs of any size train together. FK and IK commute with this (positions and offsets scale together).
"""

from __future__ import annotations

import torch

from .kinematics import joint_depths


def structural_features(parents: torch.Tensor, joint_mask: torch.Tensor, depth: torch.Tensor | None = None):
    """Integer descriptors ``(B, J)`` each: depth, degree (children), subtree size, height, leaf flag.

    Padded joints (``joint_mask`` False, parents -1) get depth 0, degree 0, size 1, height 0.
    """
    depth = joint_depths(parents) if depth is None else depth
    is_child = (parents >= 0) & joint_mask
    par = parents.clamp_min(0)
    ones = torch.ones_like(parents)
    degree = torch.zeros_like(parents).scatter_add_(1, par, is_child.long())
    size = ones.clone()
    height = torch.zeros_like(parents)
    max_depth = int(depth.max()) if depth.numel() else 0
    for d in range(max_depth, 0, -1):  # bottom-up: children of level d push into their parents
        at = (depth == d) & is_child
        size = size.scatter_add(1, par, torch.where(at, size, 0))
        height = height.scatter_reduce(1, par, torch.where(at, height + 1, 0), reduce="amax")
    leaf = (degree == 0).long()
    return {"depth": depth, "degree": degree, "size": size, "height": height, "leaf": leaf}


def log_bucket(x: torch.Tensor, buckets: int) -> torch.Tensor:
    """``floor(log2(x))`` clamped to ``[0, buckets - 1]`` for counts ``x >= 1``."""
    return torch.log2(x.clamp_min(1).float()).floor().long().clamp(0, buckets - 1)


def rest_extent(rest_pos: torch.Tensor, joint_mask: torch.Tensor) -> torch.Tensor:
    """``(B,)`` largest bounding-box side of the real rest joints (1 for a degenerate skeleton)."""
    big = torch.finfo(rest_pos.dtype).max
    m = joint_mask[..., None]
    hi = torch.where(m, rest_pos, -big).amax(1)  # (B, 3)
    lo = torch.where(m, rest_pos, big).amin(1)  # (B, 3)
    e = (hi - lo).amax(-1)
    return torch.where(e > 1e-8, e, torch.ones_like(e))


def normalisation(rest_pos: torch.Tensor, joint_mask: torch.Tensor):
    """Centre ``(B, 3)`` (rest root position) and scale ``(B,)`` (rest extent) of each sample."""
    return rest_pos[:, 0], rest_extent(rest_pos, joint_mask)

"""Per-joint structural descriptors and normalisation of a padded batch (nothing depends on joint index or name).

Structural role of a joint: depth, number of children, subtree size, height (distance to its deepest leaf)
and whether it is a leaf. These depend on the tree alone, so two isomorphic skeletons give the same roles
whatever their joint order. Computed on ``(B, J)`` parents from the ancestor matrix, with a number of ops that
depends on ``J`` only (no loop over the trees' depth levels, so a compiled step sees no data-dependent loop).

Normalisation (documented in docs/topocap.md): every clip is expressed relative to its rest root position
and divided by its rest skeleton's extent (the largest side of the bounding box of the real rest joints), so
rigs of any size train together. FK and IK commute with this (positions and offsets scale together).
"""

from __future__ import annotations

import math

import torch


def ancestor_matrix(parents: torch.Tensor) -> torch.Tensor:
    """``(B, J, J)`` float, 1 where joint ``k`` is joint ``i``'s ancestor or ``i`` itself (row ``i``, column ``k``).

    By repeated squaring of the one-step matrix (self and parent): ``ceil(log2(J))`` batched products whatever
    the trees' depths, so the number of ops depends on ``J`` only (no loop over depth levels).
    """
    b, j = parents.shape
    eye = torch.eye(j, dtype=torch.float32, device=parents.device).expand(b, j, j)
    up = torch.zeros_like(eye).scatter_(2, parents.clamp_min(0)[..., None], (parents >= 0)[..., None].float())
    step = eye + up  # self and parent
    m = step
    for _ in range(max(0, math.ceil(math.log2(max(j - 1, 1))))):  # covers ancestors up to distance 2^rounds
        m = (m @ m).clamp_max_(1.0)
    return m


def structural_features(parents: torch.Tensor, joint_mask: torch.Tensor, depth: torch.Tensor | None = None):
    """Integer descriptors ``(B, J)`` each: depth, degree (children), subtree size, height, leaf flag.

    Padded joints (``joint_mask`` False, parents -1) get depth 0, degree 0, size 1, height 0. Computed from the
    :func:`ancestor_matrix` (a fixed number of ops for a given ``J``; no loop over the trees' depth levels).
    """
    anc = ancestor_matrix(parents)  # (B, J, J) [i, k]: k is i or an ancestor of i
    if depth is None:
        depth = anc.sum(-1).long() - 1
    is_child = (parents >= 0) & joint_mask
    par = parents.clamp_min(0)
    degree = torch.zeros_like(parents).scatter_add_(1, par, is_child.long())
    real = (joint_mask | (parents < 0))[..., None].float()  # rows of real joints (padded rows only reach themselves)
    size = (anc * real).sum(1).long()  # (B, J) descendants of k, itself included
    below = (depth[:, :, None] - depth[:, None, :]).float() * anc  # (B, J, J) depth below k of each descendant i
    height = below.amax(1).long()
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

"""Per-joint queries over a frame's refined visual context: what the heads that read something of every joint
share (the joint head, :mod:`.locate`, and the motion route, :mod:`.read_motion`).

Each joint's query is the frozen CVAE's structural token of that joint (on the rig in the heading frame),
normalised and projected to the model width; it attends over its frame's context tokens. A subclass adds
what it makes of the result.
"""

from __future__ import annotations

import torch
from torch import nn

from ..attention import AttnBlock


class JointQuery(nn.Module):
    """``(N, P, D)`` context tokens of a frame and ``(N, J, Ds)`` joint queries -> ``(N, J, D)`` what each joint
    read of its frame (:meth:`read_joints`).

    Args:
        dim: the context's width D.
        skeleton_dim: the structural tokens' width Ds (the CVAE's ``dim``).
        heads: attention heads (``dim`` must divide by it).
    """

    def __init__(self, dim: int, skeleton_dim: int, heads: int):
        super().__init__()
        self.query = nn.Sequential(nn.LayerNorm(skeleton_dim), nn.Linear(skeleton_dim, dim))
        self.read = AttnBlock(dim, heads, context_dim=dim)

    def read_joints(self, context: torch.Tensor, skeleton: torch.Tensor) -> torch.Tensor:
        return self.read(self.query(skeleton), context)  # (N, J, D)

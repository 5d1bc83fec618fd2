"""The regression head's motion route (``model.aux_route=motion``): read each joint's motion in every frame from
the refined visual context, then let the frozen CVAE's own encoder turn it into z.

The default head (``aux_route=latent``) reads each frame's z with one linear map of the frame's averaged context:
it must learn again, from the video, the code the CVAE learned for the motion. This route asks instead for the
motion in the form the CVAE's encoder reads it (:meth:`topocap_model.cvae.GraphCVAE.motion_inputs`: each joint's
local rotation in 6D and its normalised offset, on the rig turned into the camera's heading frame) and encodes
it with the frozen encoder (:meth:`topocap_model.cvae.GraphCVAE.encode` with ``motion``), so z comes from a
reading of every joint in every frame. Each joint's query (the frozen CVAE's structural token of that joint,
projected to the model width) attends over its frame's context tokens, then over the frame's other joints, and
an MLP gives its nine numbers; the output starts at the rest pose (identity rotations, zero offsets).

Training (:func:`topocap_model.flow.training.flow_loss`): the z MSE and the decoded errors of the latent route
apply to the encoded reading, and with ``w_aux_motion > 0`` the reading itself is compared with the clip's
(:func:`motion_input_error`). The CVAE stays frozen; the gradient reaches the reader, the refiner and the visual
encoder through the CVAE's encoder.
"""

from __future__ import annotations

import torch
from torch import nn

from .. import rotations as R
from ..attention import AttnBlock, FFBlock
from .joint_query import JointQuery

#: Numbers per joint and frame: a 6D rotation and a 3D offset.
MOTION_WIDTH = 9


class MotionReader(JointQuery):
    """``(N, P, D)`` context tokens of a frame, ``(N, J, Ds)`` joint queries and ``(N, J)`` joint mask -> ``(N, J, 9)``
    each joint's motion input (the arguments of :class:`.joint_query.JointQuery`)."""

    def __init__(self, dim: int, skeleton_dim: int, heads: int):
        super().__init__(dim, skeleton_dim, heads)
        self.joints = AttnBlock(dim, heads)
        self.ff = FFBlock(dim, 2.0)
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, MOTION_WIDTH))
        with torch.no_grad():  # start at the rest pose: identity rotations, zero offsets
            self.out[1].weight.mul_(0.1)
            rest = torch.cat([R.quat_to_6d(torch.tensor([1.0, 0.0, 0.0, 0.0])), torch.zeros(3)])
            self.out[1].bias.copy_(rest)

    def forward(self, context: torch.Tensor, skeleton: torch.Tensor, joint_mask: torch.Tensor) -> torch.Tensor:
        x = self.read_joints(context, skeleton)  # (N, J, D)
        x = self.joints(x, mask=joint_mask[:, None])  # every joint sees the frame's others
        return self.out(self.ff(x))  # (N, J, 9)


def motion_input_error(motion: torch.Tensor, target: torch.Tensor, batch: dict) -> torch.Tensor:
    """Mean squared error, per number, of the read motion inputs ``(B, T, J, 9)`` against the clip's, over real
    frames and joints."""
    valid = batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None]  # (B, T, J)
    err = (motion.float() - target.float()).square().mean(-1)  # (B, T, J)
    return torch.where(valid, err, 0.0).sum() / valid.sum().clamp_min(1)

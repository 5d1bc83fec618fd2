"""Where each of the rig's joints is in each frame, read from the refined visual context: a training-only head
(``model.w_aux_joints``) that gives the visual side a direct signal about the pose.

The rendered training videos come with their cameras, so every frame's joints have known image positions
(``joints_camera`` and ``focal`` of :mod:`.data`, :func:`topocap_model.visual.joints.image_coordinates`): the
labels a 2D pose estimator learns from, free here. The head asks for them: each joint's query (the frozen CVAE's
structural token of that joint on the rig in the heading frame, projected to the model width) attends over its
frame's refined context tokens, and an MLP gives the joint's ``(u, v)``. The loss is their squared error over
the frames that carry evidence and the joints in front of the camera (:func:`joint_location_error`). It asks
the encoder and the refiner to find each joint in the frame, where the other losses ask only for the latent
that the whole window decodes to.
"""

from __future__ import annotations

import torch
from torch import nn

from .joint_query import JointQuery


class JointLocator(JointQuery):
    """``(N, P, D)`` context tokens of a frame and ``(N, J, Ds)`` joint queries -> ``(N, J, 2)`` image positions
    (the arguments of :class:`.joint_query.JointQuery`)."""

    def __init__(self, dim: int, skeleton_dim: int, heads: int):
        super().__init__(dim, skeleton_dim, heads)
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 2))

    def forward(self, context: torch.Tensor, skeleton: torch.Tensor) -> torch.Tensor:
        return self.out(self.read_joints(context, skeleton))  # (N, J, 2)


def joint_labels(batch: dict, visible: torch.Tensor, in_frame: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The true image positions ``(B, T, J, 2)`` of the batch's joints under its recorded cameras and where they
    count ``(B, T, J)``: frames with evidence (``visible (B, T)``), the rig's real joints, joints in front of the
    camera and, with ``in_frame``, inside the frame."""
    from ..visual.joints import image_coordinates

    cam = batch["joints_camera"].float()  # (B, T, J, 3)
    uv = image_coordinates(cam, batch["focal"].float()[:, None, None])  # (B, T, J, 2)
    valid = visible[:, :, None] & batch["joint_mask"][:, None] & (cam[..., 2] < 0)  # (B, T, J)
    if in_frame:
        valid = valid & (uv.abs() <= 1.0).all(-1)
    return uv, valid


def joint_location_error(
    uv_hat: torch.Tensor, batch: dict, visible: torch.Tensor, in_frame: bool = False
) -> torch.Tensor:
    """Mean squared distance (normalised image units: 2 across the frame) between the predicted ``uv_hat
    (B, T, J, 2)`` and the true image positions of the batch's joints, over frames with evidence (``visible
    (B, T)``), the rig's real joints, and joints in front of the camera; with ``in_frame`` only the joints inside
    the frame (a detector's soft keypoint cannot leave it)."""
    uv, valid = joint_labels(batch, visible, in_frame)
    err = (uv_hat.float() - uv).square().sum(-1)  # (B, T, J)
    return torch.where(valid, err, 0.0).sum() / valid.sum().clamp_min(1)

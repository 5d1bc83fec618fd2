"""Where each of the rig's joints is in each frame, as the videos' cameras see them: the labels and the loss that
supervise the keypoint encoder's detections (``model.w_keypoints``, :mod:`topocap_model.visual.keypoints`).

The rendered training videos come with their cameras, so every frame's joints have known image positions
(``joints_camera`` and ``focal`` of :mod:`.data`, :func:`topocap_model.visual.joints.image_coordinates`): the
labels a 2D pose estimator learns from, free here. The loss is the squared error of predicted positions over the
frames that carry evidence and the joints in front of the camera (:func:`joint_location_error`).
"""

from __future__ import annotations

import torch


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

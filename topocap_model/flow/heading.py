"""The camera's heading frame: where the flow model's motion is expressed, so that a video can determine it.

A training video is rendered from a camera at a random azimuth all round the character. In the world frame,
the direction in which a creature travels is then not in its video at all: the same footage, seen from a
camera turned by some angle about the up axis, shows a creature travelling in a direction turned by that
angle. A model that predicts world-frame motion can at best predict the mean over directions, no travel,
which is the first-frame baseline. The flow model therefore works in the camera's **heading frame**: the
world turned about the up axis (+Y) so that the camera's horizontal view direction is −Z (a camera in front
of a glTF character that faces +Z sees it so).

Turning the whole character (rest pose and motion) by a rotation ``Y`` about a vertical axis through a
point ``c`` leaves its local motion unchanged: with ``m' = Y m`` and ``p' = c + Y (p − c)`` for every joint,
the forward kinematics of ``docs/conventions.md`` give ``m*' = Y m*`` and ``p*' = c + Y (p* − c)`` from the
same local rotations ``r`` and elastic offsets ``o`` (by induction from the root, whose parent is the
identity). So the heading frame needs no change of the motion: the rig's rest pose is turned
(:func:`turn_rig`) before the CVAE encodes a clip or decodes a latent, and the decoded ``(r, o)`` apply to
the rig as it is, in the world frame. A video without a known camera (``topocap animate`` on a user's
video) is taken as seen by a camera looking down −Z.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import torch

from .. import rotations as R


def camera_yaw(camera: str | dict[str, Any], frame: int = 0) -> float | None:
    """The turn ``θ`` (radians) about +Y that takes the recorded camera's view direction onto −Z.

    ``camera`` is the ``videos`` table's JSON (``pose``: the camera-to-world 4x4, OpenGL axes, or one per
    frame, of which ``frame``'s is used); None when it records no pose (the camera is unknown). A camera
    looking straight down uses the top of its image instead. ValueError for a pose that is not a 4x4 matrix.
    """
    cam = json.loads(camera) if isinstance(camera, str) else camera
    if not isinstance(cam, dict) or cam.get("pose") is None:
        return None
    pose = np.asarray(cam["pose"], dtype=np.float64)
    if pose.ndim == 3:
        pose = pose[min(max(frame, 0), len(pose) - 1)]
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError(f"camera pose must be a finite 4x4 matrix (or one per frame), got shape {pose.shape}")
    forward = -pose[:3, 2]  # the camera looks down its -Z
    if math.hypot(forward[0], forward[2]) < 1e-6:
        forward = pose[:3, 1]  # looking straight down: the image's top points forward
    # R_y(θ) adds θ to the heading atan2(x, z); −Z has heading π
    return float(math.remainder(math.pi - math.atan2(forward[0], forward[2]), 2 * math.pi))


def yaw_quaternion(yaw: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` unit quaternions (w, x, y, z) of turns by ``yaw (B,)`` radians about +Y."""
    half = 0.5 * yaw
    zero = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zero, torch.sin(half), zero], -1)


def turn_rig(batch: dict, yaw: torch.Tensor) -> dict:
    """A shallow copy of ``batch`` whose rest pose is turned by ``yaw (B,)`` about the vertical through each
    rig's rest root: ``rest_rotations`` ``Y m`` and ``rest_positions`` ``p0 + Y (p − p0)``. Local rotations
    and offsets are kept, so the posed character turns the same way (module docstring)."""
    rr, rp = batch["rest_rotations"], batch["rest_positions"]  # (B, J, 4), (B, J, 3)
    q = yaw_quaternion(yaw.to(device=rr.device, dtype=rr.dtype))[:, None]  # (B, 1, 4)
    pivot = rp[:, :1]  # (B, 1, 3) the rest root
    real = batch["joint_mask"][..., None] if "joint_mask" in batch else torch.ones_like(rp[..., :1], dtype=torch.bool)
    out = dict(batch)
    out["rest_rotations"] = torch.where(real, R.mul(q, rr), rr)  # padding joints stay as the loader made them
    out["rest_positions"] = torch.where(real, pivot + R.rotate(q, rp - pivot), rp)
    return out

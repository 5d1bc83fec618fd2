"""Reconstruction metrics of the paper's Sec. 5.1 on padded batches; each returns per-sample values ``(B,)``.

Positions are compared after the rest-skeleton normalisation of docs/conventions.md: each sample is scaled so
its **true** rest skeleton's largest bounding-box side is ``extent_mm`` (default :data:`EXTENT_MM` = 1000 mm).

- MPJPE (mm): mean over real joints and frames of ``‖p̂* − p*‖``.
- MPJVE (mm per frame): mean over real joints and consecutive real frame pairs of ``‖Δp̂* − Δp*‖``.
- CD (in units of the rest extent, i.e. ``extent_mm`` = 1): two-sided Chamfer distance between the
  predicted and the true skeleton point sets (joints plus ``bone_samples`` points inside every bone), per
  frame, ``(mean_pred→true + mean_true→pred) / 2``, averaged over real frames. The two skeletons may differ.
- GD (radians): ``2 acos |⟨q̂, q⟩|`` averaged over real joints and frames (the evaluator passes local rotations).

Two more split MPJPE into where the skeleton is and how it is posed (:func:`pose_and_travel`):

- pose MPJPE (mm): MPJPE after removing, per frame, the centroid of the real joints from each skeleton;
- travel (mm): mean over real frames of the distance between the two centroids.

(Per frame, the mean squared joint error is exactly the squared centroid error plus the mean squared centred
error; the two means above are the plain, not squared, forms, so they do not add up to MPJPE exactly.)

:func:`travel_along_view` splits the travel error once more, by the axes of the video camera's heading frame
(lateral, vertical, along the view): what a monocular video shows directly and what it shows only through
a change of size. It is a diagnostic (``python -m experiments.flow_diagnostics``), not a table
column.
"""

from __future__ import annotations

import torch

from . import kinematics as K
from . import rotations as R
from .structure import rest_extent

#: The rest skeleton's largest bounding-box side after normalisation, in millimetres.
EXTENT_MM = 1000.0
#: The metrics :func:`reconstruction_metrics` returns, by key, in the order the evaluation tables show them.
METRICS = ("mpjpe", "mpjve", "cd", "gd", "pose", "travel")


def mm_scale(rest_pos: torch.Tensor, joint_mask: torch.Tensor, extent_mm: float = EXTENT_MM) -> torch.Tensor:
    """``(B,)`` factor from metres to normalised millimetres."""
    return extent_mm / rest_extent(rest_pos, joint_mask)


def _per_sample_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.expand_as(x).to(x.dtype)
    return (x * m).flatten(1).sum(1) / m.flatten(1).sum(1).clamp_min(1.0)


def mpjpe(pred, true, joint_mask, frame_mask, scale) -> torch.Tensor:
    """Per-sample MPJPE. ``pred``/``true (B, T, J, 3)`` in metres, ``scale (B,)`` from :func:`mm_scale`."""
    err = (pred - true).norm(dim=-1) * scale[:, None, None]  # (B, T, J) mm
    return _per_sample_mean(err, frame_mask[:, :, None] & joint_mask[:, None, :])


def joint_centroid(pos: torch.Tensor, joint_mask: torch.Tensor) -> torch.Tensor:
    """``(B, T, 1, 3)`` per frame, the mean of ``pos (B, T, J, 3)`` over the real joints of ``joint_mask (B, J)``."""
    m = joint_mask[:, None, :, None].to(pos.dtype)  # (B, 1, J, 1)
    return (pos * m).sum(2, keepdim=True) / m.sum(2, keepdim=True).clamp_min(1.0)


def pose_and_travel(pred, true, joint_mask, frame_mask, scale) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample pose MPJPE and travel error ``(B,)`` (see the module docstring); arguments as :func:`mpjpe`."""
    c_pred, c_true = joint_centroid(pred, joint_mask), joint_centroid(true, joint_mask)  # (B, T, 1, 3)
    pose = mpjpe(pred - c_pred, true - c_true, joint_mask, frame_mask, scale)
    travel = (c_pred - c_true)[:, :, 0].norm(dim=-1) * scale[:, None]  # (B, T) mm
    return pose, _per_sample_mean(travel, frame_mask)


def travel_along_view(pred, true, joint_mask, frame_mask, scale, yaw) -> torch.Tensor:
    """Per-sample travel error along the camera heading frame's axes ``(B, 3)``, mm: the mean over real frames of
    the centroid error's absolute component across the view (x, lateral), up (y) and along the view (z, depth).

    ``yaw (B,)`` is each video's turn about +Y that takes its camera's view direction onto −Z
    (:func:`topocap_model.flow.heading.camera_yaw`); positions are in the world frame. Other arguments as
    :func:`mpjpe`.
    """
    d = joint_centroid(pred - true, joint_mask)[:, :, 0]  # (B, T, 3) the centroids' difference
    c, s = torch.cos(yaw).to(d.dtype)[:, None], torch.sin(yaw).to(d.dtype)[:, None]  # (B, 1)
    along = torch.stack([c * d[..., 0] + s * d[..., 2], d[..., 1], c * d[..., 2] - s * d[..., 0]], -1)  # R_y(yaw) d
    err = along.abs() * scale[:, None, None]  # (B, T, 3)
    return torch.stack([_per_sample_mean(err[..., k], frame_mask) for k in range(3)], -1)


def mpjve(pred, true, joint_mask, frame_mask, scale) -> torch.Tensor:
    """Per-sample MPJVE (mm per frame); samples with one frame give 0."""
    dv = (pred[:, 1:] - pred[:, :-1]) - (true[:, 1:] - true[:, :-1])  # (B, T-1, J, 3)
    err = dv.norm(dim=-1) * scale[:, None, None]
    pair = frame_mask[:, 1:] & frame_mask[:, :-1]
    return _per_sample_mean(err, pair[:, :, None] & joint_mask[:, None, :])


def skeleton_points(pos: torch.Tensor, parents: torch.Tensor, joint_mask: torch.Tensor, bone_samples: int = 3):
    """Joints plus ``bone_samples`` evenly spaced interior points of every bone.

    Returns points ``(B, T, J * (1 + bone_samples), 3)`` and their mask ``(B, J * (1 + bone_samples))``.
    """
    b, t, j, _ = pos.shape
    par = parents.clamp_min(0)
    ppos = pos.gather(2, par[:, None, :, None].expand(b, t, j, 3))  # (B, T, J, 3)
    frac = torch.arange(1, bone_samples + 1, dtype=pos.dtype, device=pos.device) / (bone_samples + 1)  # (S,)
    inner = ppos[..., None, :] + frac[:, None] * (pos - ppos)[..., None, :]  # (B, T, J, S, 3)
    pts = torch.cat([pos, inner.flatten(2, 3)], 2)
    bone = (parents >= 0) & joint_mask
    mask = torch.cat([joint_mask, bone[..., None].expand(b, j, bone_samples).flatten(1)], 1)
    return pts, mask


def chamfer(pred_pts, pred_mask, true_pts, true_mask, frame_mask, unit) -> torch.Tensor:
    """Per-sample two-sided Chamfer distance (see module docstring); ``unit (B,)`` divides distances."""
    b, t = pred_pts.shape[:2]
    d = torch.cdist(pred_pts.flatten(0, 1), true_pts.flatten(0, 1)).view(b, t, pred_pts.shape[2], true_pts.shape[2])
    big = torch.finfo(d.dtype).max
    d = torch.where(true_mask[:, None, None, :], d, big)
    p2t = d.amin(-1)  # (B, T, P)
    d = torch.where(pred_mask[:, None, :, None], d, big)
    t2p = d.amin(-2)  # (B, T, Q)
    m1, m2 = pred_mask[:, None].to(d.dtype), true_mask[:, None].to(d.dtype)
    p2t = (torch.where(pred_mask[:, None], p2t, 0) * m1).sum(-1) / m1.sum(-1).clamp_min(1)
    t2p = (torch.where(true_mask[:, None], t2p, 0) * m2).sum(-1) / m2.sum(-1).clamp_min(1)
    per_frame = 0.5 * (p2t + t2p) / unit[:, None]  # (B, T)
    return _per_sample_mean(per_frame, frame_mask)


def chamfer_skeletons(
    pred_pos,
    pred_parents,
    pred_joint_mask,
    true_pos,
    true_parents,
    true_joint_mask,
    frame_mask,
    true_rest_pos,
    bone_samples: int = 3,
) -> torch.Tensor:
    """CD between two (possibly different) skeletons, in units of the true rest extent."""
    pp, pm = skeleton_points(pred_pos, pred_parents, pred_joint_mask, bone_samples)
    tp, tm = skeleton_points(true_pos, true_parents, true_joint_mask, bone_samples)
    return chamfer(pp, pm, tp, tm, frame_mask, rest_extent(true_rest_pos, true_joint_mask))


def geodesic(pred_q, true_q, joint_mask, frame_mask) -> torch.Tensor:
    """Per-sample mean geodesic distance (radians) of ``(B, T, J, 4)`` quaternions."""
    return _per_sample_mean(R.geodesic(pred_q, true_q, eps=0.0), frame_mask[:, :, None] & joint_mask[:, None, :])


def posed_positions(batch: dict, local_rot: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint positions ``(B, T, J, 3)`` (metres) of a predicted motion and of the batch's true one, both posed by FK
    on the batch's own skeletons."""
    par, rr, rp = batch["parents"], batch["rest_rotations"], batch["rest_positions"]
    plan = K.level_plan(par, batch.get("depth"))
    _, pred = K.forward(par, rr, rp, local_rot.float(), offsets.float(), plan=plan)
    _, true = K.forward(par, rr, rp, batch["rotations"], batch["offsets"], plan=plan)
    return pred, true


def reconstruction_metrics(batch: dict, local_rot: torch.Tensor, offsets: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample MPJPE, MPJVE, CD, GD, pose MPJPE and travel ``(B,)`` of a predicted motion on the batch's own
    skeletons.

    ``local_rot (B, T, J, 4)`` and ``offsets (B, T, J, 3)`` (metres) are posed by FK on the batch's skeletons and
    compared with the batch's true motion; the model and the trivial baselines are both scored by this.
    """
    par, rp = batch["parents"], batch["rest_positions"]
    pred, true = posed_positions(batch, local_rot, offsets)  # (B, T, J, 3) metres
    jm, fm = batch["joint_mask"], batch["frame_mask"]
    mm = mm_scale(rp, jm)
    pose, travel = pose_and_travel(pred, true, jm, fm, mm)
    return {
        "mpjpe": mpjpe(pred, true, jm, fm, mm),
        "mpjve": mpjve(pred, true, jm, fm, mm),
        "cd": chamfer_skeletons(pred, par, jm, true, par, jm, fm, rp),
        "gd": geodesic(local_rot.float(), batch["rotations"], jm, fm),
        "pose": pose,
        "travel": travel,
    }

"""Training objectives of the Graph CVAE (the paper's Sec. 4.3, "Training Objectives"), every weight in the config.

All terms are masked means over real joints and frames, in the normalised frame (rest extent 1):
positions (MSE), global rotation matrices (MSE), the quaternion cosine loss ``1 − ⟨q, q̂⟩²`` (double-cover
safe), velocity and acceleration of global positions (MSE of first and second differences over real frame
pairs and triples), a small local term (rotation matrices and offsets) and the KL divergence of z.
"""

from __future__ import annotations

import torch

from . import kinematics as K
from . import rotations as R
from .cvae import CVAEConfig, normalised_offsets


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x (B, T, J)`` where ``mask`` (broadcastable) is True (0 when nothing is)."""
    m = mask.expand_as(x).to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


@torch.no_grad()
def targets(batch: dict, out: dict) -> dict:
    """Ground-truth globals and locals in the model's normalised frame (no gradient: they are data).

    Rotations come both as quaternions and as matrices (``global_mat``, ``local_mat``); FK by pointer doubling.
    """
    rest = (batch["rest_positions"] - out["centre"][:, None]) / out["scale"][:, None, None]
    rest = torch.where(batch["joint_mask"][..., None], rest, 0)
    off = normalised_offsets(batch["offsets"], out["scale"], out["root_shift"])
    g_rot, g_pos = K.forward_doubling(batch["parents"], batch["rest_rotations"], rest, batch["rotations"], off)
    return {
        "global_pos": g_pos,
        "global_rot": g_rot,
        "local_rot": batch["rotations"],
        "local_off": off,
        "global_mat": R.to_matrix(g_rot),
        "local_mat": R.to_matrix(batch["rotations"]),
    }


def _trace(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``tr(aᵀ b)`` of ``(..., 3, 3)`` matrices, ``(...)``."""
    return (a * b).flatten(-2).sum(-1)


def cvae_loss(out: dict, batch: dict, cfg: CVAEConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted total loss and its parts (as floats, for logging); see :func:`cvae_loss_terms`."""
    total, parts = cvae_loss_terms(out, batch, cfg)
    return total, {k: float(v.detach()) for k, v in parts.items()}


def cvae_loss_terms(out: dict, batch: dict, cfg: CVAEConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted total loss and its parts as tensors (no host sync: what a compiled step returns).

    The rotation terms work on the decoder's rotation matrices. For rotations ``A``, ``B`` with quaternions
    ``a``, ``b``: ``‖A − B‖²_F = 6 − 2 tr(AᵀB)`` and ``1 − ⟨a, b⟩² = (3 − tr(AᵀB)) / 4``, so both the matrix MSE
    and the quaternion cosine loss come from one trace (the same values as computing them from quaternions).
    """
    tgt = targets(batch, out)
    jm, fm = batch["joint_mask"], batch["frame_mask"]
    valid = fm[:, :, None] & jm[:, None, :]  # (B, T, J)
    p, pt = out["global_pos"], tgt["global_pos"]
    parts = {"pos": _masked_mean((p - pt).square().sum(-1), valid)}
    tr = _trace(out["global_mat"], tgt["global_mat"])  # (B, T, J)
    parts["rot"] = _masked_mean(6.0 - 2.0 * tr, valid)
    parts["quat"] = _masked_mean((3.0 - tr) * 0.25, valid)
    local = 6.0 - 2.0 * _trace(out["local_mat"], tgt["local_mat"])
    parts["local"] = _masked_mean(local + (out["local_off"] - tgt["local_off"]).square().sum(-1), valid)
    v2 = valid[:, 1:] & valid[:, :-1]  # (B, T-1, J)
    dv = (p[:, 1:] - p[:, :-1]) - (pt[:, 1:] - pt[:, :-1])
    parts["vel"] = _masked_mean(dv.square().sum(-1), v2) if p.shape[1] > 1 else p.new_zeros(())
    v3 = v2[:, 1:] & v2[:, :-1]  # (B, T-2, J)
    if p.shape[1] > 2:
        acc = (p[:, 2:] - 2 * p[:, 1:-1] + p[:, :-2]) - (pt[:, 2:] - 2 * pt[:, 1:-1] + pt[:, :-2])
        parts["acc"] = _masked_mean(acc.square().sum(-1), v3)
    else:
        parts["acc"] = p.new_zeros(())
    if "decoded_root" in out and out.get("placed", False):
        # the root passes through from the input: its decoded position (what a decode without input motion
        # gives, e.g. the flow model's) is still trained, as the position term would without the placement
        parts["root"] = _masked_mean((out["decoded_root"] - pt[:, :, 0]).square().sum(-1), fm)
    else:
        parts["root"] = p.new_zeros(())
    mu, logvar = out["mu"], out["logvar"]
    kl = -0.5 * (1 + logvar - mu.square() - logvar.exp())  # (B, T, L, d)
    parts["kl"] = _masked_mean(kl.mean((-1, -2)), fm)
    w_vel = cfg.w_vel if cfg.velocity_loss else 0.0
    weights = {
        "pos": cfg.w_pos,
        "root": cfg.w_pos,
        "rot": cfg.w_rot,
        "quat": cfg.w_quat,
        "local": cfg.w_local,
        "vel": w_vel,
        "acc": cfg.w_acc,
        "kl": cfg.w_kl,
    }
    total = sum(w * parts[k] for k, w in weights.items())
    return total, parts

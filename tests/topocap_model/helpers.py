"""Test-local batch builder in the batch-contract form (mobjaverse.torch_data's collate output), from clips."""

from __future__ import annotations

import numpy as np
import torch

from mobjaverse import synthetic
from mobjaverse.topology import children_lists, joint_depths


def make_clips(n: int = 3, joints=(5, 9, 7), frames: int = 12, seed: int = 0):
    return [synthetic.make_clip(i, num_joints=joints[i % len(joints)], num_frames=frames, seed=seed) for i in range(n)]


def batch_from_clips(clips, window: int | None = None, dtype=torch.float32) -> dict:
    """Pad clips to the batch's max J and to ``window`` frames (default: the longest clip)."""
    b = len(clips)
    j = max(c.skeleton.num_joints for c in clips)
    t = window or max(c.motion.num_frames for c in clips)
    rot = np.zeros((b, t, j, 4))
    rot[..., 0] = 1
    off = np.zeros((b, t, j, 3))
    rr = np.zeros((b, j, 4))
    rr[..., 0] = 1
    rp = np.zeros((b, j, 3))
    par = -np.ones((b, j), np.int64)
    jm = np.zeros((b, j), bool)
    fm = np.zeros((b, t), bool)
    nb = np.zeros((b, j, j), bool)
    depth = np.zeros((b, j), np.int64)
    w = np.zeros((b, j), np.float32)
    for i, c in enumerate(clips):
        s, m = c.skeleton, c.motion
        n, f = s.num_joints, min(m.num_frames, t)
        rot[i, :f, :n] = m.rotations[:f]
        off[i, :f, :n] = m.offsets[:f]
        rr[i, :n] = s.rest_rotations
        rp[i, :n] = s.rest_positions
        par[i, :n] = s.parents
        jm[i, :n] = True
        fm[i, :f] = True
        depth[i, :n] = joint_depths(s.parents)
        w[i, :n] = c.joint_skin_weight
        for k in range(j):
            nb[i, k, k] = True
        for k, kids in enumerate(children_lists(s.parents)):
            p = s.parents[k]
            if p >= 0:
                nb[i, k, p] = True
            for ch in kids:
                nb[i, k, ch] = True
    as_t = lambda x: torch.tensor(x, dtype=dtype)  # noqa: E731
    return {
        "rotations": as_t(rot),
        "offsets": as_t(off),
        "rest_rotations": as_t(rr),
        "rest_positions": as_t(rp),
        "parents": torch.tensor(par),
        "joint_mask": torch.tensor(jm),
        "frame_mask": torch.tensor(fm),
        "neighbour_mask": torch.tensor(nb),
        "depth": torch.tensor(depth),
        "joint_skin_weight": torch.tensor(w),
        "num_joints": torch.tensor([c.skeleton.num_joints for c in clips]),
        "num_frames": torch.tensor([min(c.motion.num_frames, t) for c in clips]),
        "fps": torch.tensor([c.motion.fps for c in clips], dtype=torch.float32),
        "clip_id": [c.clip_id for c in clips],
        "topology_hash": [c.skeleton.topology_hash for c in clips],
        "start": torch.zeros(b, dtype=torch.int64),
    }


def loss_and_grads(model, batch, cfg):
    """The CVAE loss, its parts and every parameter's gradient, with the reparameterisation noise seeded."""
    from topocap_model.losses import cvae_loss

    torch.manual_seed(5)
    loss, parts = cvae_loss(model(batch), batch, cfg)
    return loss, parts, torch.autograd.grad(loss, list(model.parameters()), allow_unused=True)


def perturbed_model(cfg, seed: int = 0):
    """A GraphCVAE of ``cfg`` whose parameters are nudged off their initial values (zero-initialised heads
    too), so that every parameter gets a gradient."""
    from topocap_model.cvae import GraphCVAE

    torch.manual_seed(seed)
    model = GraphCVAE(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model

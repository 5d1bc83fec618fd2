"""Trivial reconstruction baselines, scored exactly like the CVAE (``topocap eval cvae`` prints their rows).

A number such as "MPJPE 120 mm" means little alone; these three predictors need no training and show what a
model must beat:

- ``rest pose``: every frame is the rig's rest pose (identity local rotations, zero elastic offsets), with
  the root placed where the window's root starts (its first-frame offset). This is exactly what an untrained
  CVAE with ``root_motion: decoded`` outputs (its zero-initialised decoder gives the rest pose and the root shift
  is added back); with the default ``input`` the untrained CVAE's rest pose follows the input's root.
- ``first frame held``: every frame repeats the window's first real frame (local rotations and offsets).
- ``first frame, input root``: the first frame's pose carried by the input's root (the root's local rotation and
  offset of every frame, every other joint's of the first frame). This is what an untrained CVAE decoding from the
  first frame (``reference: first_frame``) with the default ``root_motion: input`` outputs, so a model that passes
  the first frame and the root through shows what its latent adds by beating this row.

All are evaluated on the same windows (each clip's first ``window`` frames) and with the same metrics
(:func:`topocap_model.metrics.reconstruction_metrics`) as the model.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch.utils.data import DataLoader

from . import metrics as M

BASELINES = ("rest pose", "first frame held", "first frame, input root")


def predict(name: str, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations ``(B, T, J, 4)`` and offsets ``(B, T, J, 3)`` (metres) of baseline ``name``."""
    rot, off = batch["rotations"], batch["offsets"]
    if name == "rest pose":
        r = torch.zeros_like(rot)
        r[..., 0] = 1.0
        o = torch.zeros_like(off)
        o[:, :, 0] = off[:, :1, 0]  # the root starts where the clip's root starts
        return r, o
    if name == "first frame held":
        return rot[:, :1].expand_as(rot).clone(), off[:, :1].expand_as(off).clone()
    if name == "first frame, input root":
        r, o = predict("first frame held", batch)
        r[:, :, 0], o[:, :, 0] = rot[:, :, 0], off[:, :, 0]
        return r, o
    raise ValueError(f"unknown baseline {name!r}; choose from {list(BASELINES)}")


def batch_metrics(name: str, batch: dict) -> dict[str, torch.Tensor]:
    """Per-sample metrics ``(B,)`` of baseline ``name`` on ``batch``."""
    r, o = predict(name, batch)
    return M.reconstruction_metrics(batch, r, o)


@torch.no_grad()
def evaluate(
    name: str,
    data: str | os.PathLike,
    split: str | None,
    window: int | None = 64,
    batch_size: int = 16,
    max_clips: int | None = None,
) -> dict[str, Any]:
    """Mean metrics of baseline ``name`` over the clips of ``split`` (same windows as the model's evaluation)."""
    from mobjaverse.torch_data import ClipWindowDataset, collate

    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {list(BASELINES)}")
    ds = ClipWindowDataset(data, window=window, split=split, random_crop=False, min_frames=2)
    if max_clips is not None:
        ds.indices = ds.indices[:max_clips]
    sums: dict[str, float] = {}
    n = 0
    for batch in DataLoader(ds, batch_size=batch_size, shuffle=False, collate_fn=collate):
        for k, v in batch_metrics(name, batch).items():
            sums[k] = sums.get(k, 0.0) + float(v.sum())
        n += len(batch["clip_id"])
    return {
        "model": name,
        "split": split or "all",
        "clips": n,
        **{k: (sums[k] / n if n else float("nan")) for k in M.METRICS},
    }

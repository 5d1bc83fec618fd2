"""Reconstruction evaluation per split (``topocap eval cvae``): MPJPE, MPJVE, CD and GD (see metrics.py).

Each clip of a split contributes its first ``window`` frames (``window=None``: the whole clip), encoded with
the mean of z (no sampling) and decoded on its own skeleton. Values are averaged over clips.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch.utils.data import DataLoader

from mobjaverse.shards import ShardReader

from . import metrics as M
from .cvae import GraphCVAE
from .train import to_device

SPLITS = ("val_seen", "val_unseen")
COLUMNS = (("MPJPE (mm)", "mpjpe"), ("MPJVE (mm/frame)", "mpjve"), ("CD (extent)", "cd"), ("GD (rad)", "gd"))


def batch_metrics(model: GraphCVAE, batch: dict) -> dict[str, torch.Tensor]:
    """Per-sample metrics ``(B,)`` of reconstructing ``batch`` on its own skeletons."""
    out = model(batch, sample=False)
    return M.reconstruction_metrics(batch, out["local_rot"], out["offsets_m"])


@torch.no_grad()
def evaluate(model: GraphCVAE, data: str | os.PathLike, split: str | None, window: int | None = 64,
             batch_size: int = 16, device: str | torch.device = "cpu",
             max_clips: int | None = None) -> dict[str, Any]:  # fmt: skip
    """Mean metrics over the clips of ``split`` (``clips`` is their number; 0 when the split is empty)."""
    from mobjaverse.torch_data import ClipWindowDataset, collate

    ds = ClipWindowDataset(data, window=window, split=split, random_crop=False, min_frames=2)
    if max_clips is not None:
        ds.indices = ds.indices[:max_clips]
    sums = {k: 0.0 for _, k in COLUMNS}
    n = 0
    model.eval()
    for batch in DataLoader(ds, batch_size=batch_size, shuffle=False, collate_fn=collate):
        vals = batch_metrics(model, to_device(batch, device))
        for k in sums:
            sums[k] += float(vals[k].sum())
        n += len(batch["clip_id"])
    return {"split": split or "all", "clips": n, **{k: (v / n if n else float("nan")) for k, v in sums.items()}}


def available_splits(data: str | os.PathLike) -> list[str | None]:
    """The evaluation splits present in the clip table (None: the table has no splits at all)."""
    splits = set(ShardReader(data, "clips", columns=["split"]).read_column("split").to_pylist())
    present = [s for s in SPLITS if s in splits]
    if present:
        return present
    return [None] if splits == {None} else []


def format_table(rows: list[dict[str, Any]], label: str = "split") -> str:
    """A Markdown table of :func:`evaluate` results (units in the headers).

    When a row has a ``model`` key (e.g. the trivial baselines of :mod:`topocap_model.baselines`), a
    ``model`` column follows the label; rows without one are the evaluated checkpoint.
    """
    with_model = any("model" in r for r in rows)
    head = f"| {label} | " + ("model | " if with_model else "") + "clips | " + " | ".join(h for h, _ in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 2 + with_model)
    body = []
    for r in rows:
        vals = " | ".join(f"{r[k]:.2f}" if k in ("mpjpe", "mpjve") else f"{r[k]:.4f}" for _, k in COLUMNS)
        model = f"{r.get('model', 'checkpoint')} | " if with_model else ""
        body.append(f"| {r.get(label, r['split'])} | {model}{r['clips']} | {vals} |")
    return "\n".join([head, sep, *body])

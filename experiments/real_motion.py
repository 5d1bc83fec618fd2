"""Real rigs held out by rig: the curated clips of real assets folded over their rigs, with generated creatures as
an addition to the training data, and the motion statistics of both.

:func:`fold_dataset` writes a shard folder whose ``split`` column says which real rigs are held out: the real
rigs (``rig_hash``) are dealt into ``folds`` groups in hash order, the clips of group ``fold`` become
``val_unseen`` and every other real clip ``train``; generated clips (:mod:`.synthetic_data`, ``travel`` scaling
their root travel) keep their own splits. ``topocap eval cvae --groups`` then reports the real groups and the
generated one apart (:func:`topocap_model.evaluate.clip_group`).

:func:`motion_stats` measures what a reconstruction must carry: per clip the root speed and the mean joint speed
(rest extents per frame) and the root travel over a window (rest extents), averaged per group.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from mobjaverse.records import clip_to_row, row_to_clip
from mobjaverse.shards import ShardReader, ShardWriter

log = logging.getLogger(__name__)


def real_rigs(src: str | os.PathLike) -> list[str]:
    """The rig hashes of ``src``'s clips, sorted (the fold order)."""
    return sorted(set(ShardReader(src, "clips", columns=["rig_hash"]).read_column("rig_hash").to_pylist()))


def fold_dataset(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    folds: int,
    fold: int,
    generated: dict | None = None,
) -> dict[str, int]:
    """Write ``dst/clips``: ``src``'s clips with the rigs of ``fold`` (of ``folds``) as ``val_unseen`` and the
    others as ``train``, plus, with ``generated`` (keyword arguments of
    :func:`.synthetic_data.write_dataset`), a generated corpus; returns the clips written per split."""
    if not 0 <= fold < folds:
        raise ValueError(f"fold must be in [0, {folds}), got {fold}")
    rigs = real_rigs(src)
    held = set(rigs[fold::folds])
    reader = ShardReader(src, "clips", cache_dir=None)
    counts: dict[str, int] = {}
    dst = Path(dst)
    with ShardWriter(dst, "clips", prefix="real") as w:
        for i in range(len(reader)):
            row = reader.row(i)
            clip = row_to_clip(row)
            split = "val_unseen" if row["rig_hash"] in held else "train"
            w.write(clip_to_row(clip.replace(meta_update={"split": split})))
            counts[split] = counts.get(split, 0) + 1
    if generated is not None:
        from .synthetic_data import write_dataset

        write_dataset(dst, **generated)
        gen = ShardReader(dst, "clips", columns=["source_format", "split"])
        fmts, splits = gen.read_column("source_format").to_pylist(), gen.read_column("split").to_pylist()
        for fmt, split in zip(fmts, splits, strict=True):
            if fmt == "synthetic":
                counts[f"generated {split}"] = counts.get(f"generated {split}", 0) + 1
    log.info("fold %d/%d: %d of %d real rigs held out; clips %s", fold, folds, len(held), len(rigs), counts)
    return counts


def clip_motion(clip, window: int = 16) -> dict[str, float]:
    """Speeds (rest extents per frame) and root travel over the first ``window`` frames (rest extents) of a clip."""
    import torch

    from topocap_model import kinematics as K
    from topocap_model.structure import normalisation

    s, m = clip.skeleton, clip.motion
    as_t = lambda x: torch.as_tensor(np.array(x, np.float32))[None]  # noqa: E731
    par = torch.as_tensor(s.parents.astype(np.int64))[None]
    _, pos = K.forward_doubling(
        par, as_t(s.rest_rotations), as_t(s.rest_positions), as_t(m.rotations), as_t(m.offsets)
    )
    _, scale = normalisation(as_t(s.rest_positions), torch.ones(1, s.num_joints, dtype=torch.bool))
    pos = (pos[0] / scale[0]).numpy()  # (T, J, 3) rest extents
    vel = np.linalg.norm(np.diff(pos, axis=0), axis=-1) if len(pos) > 1 else np.zeros((1, s.num_joints))
    w = min(window, len(pos))
    return {
        "root_speed": float(vel[:, 0].mean()),
        "joint_speed": float(vel.mean()),
        "travel": float(np.linalg.norm(pos[w - 1, 0] - pos[0, 0])),
    }


def motion_stats(data: str | os.PathLike, window: int = 16) -> list[dict]:
    """Per clip group (:func:`topocap_model.evaluate.clip_group`) the clips and their mean :func:`clip_motion`."""
    from topocap_model.evaluate import GROUPS, clip_group

    reader = ShardReader(data, "clips", cache_dir=None)
    per: dict[str, list[dict]] = {}
    for i in range(len(reader)):
        row = reader.row(i)
        per.setdefault(clip_group(row), []).append(clip_motion(row_to_clip(row), window))
    return [
        {"group": g, "clips": len(per[g]), **{k: float(np.mean([c[k] for c in per[g]])) for k in per[g][0]}}
        for g in GROUPS
        if g in per
    ]


def format_stats(rows: list[dict], window: int) -> str:
    """A Markdown table of :func:`motion_stats` rows."""
    head = (
        f"| group | clips | root speed (extent/frame) | joint speed (extent/frame) "
        f"| travel in {window} frames (extent) |"
    )
    body = [
        f"| {r['group']} | {r['clips']} | {r['root_speed']:.4f} | {r['joint_speed']:.4f} | {r['travel']:.3f} |"
        for r in rows
    ]
    return "\n".join([head, "|---|---|---|---|---|", *body])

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
from topocap_model.baselines import BASELINES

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


def summarise(runs: list[str | os.PathLike]) -> str:
    """One Markdown table per window over the folds' ``per_clip.csv`` (of ``python -m experiments.cpu_recipe
    --curated``): every held-out real clip once (each fold holds out its own rigs), per real group, then the
    generated clips of the first run (every fold has the same generated corpus), labelled as such."""
    import csv

    from topocap_model.evaluate import COLUMNS, GROUPS

    keep = ("mpjpe", "mpjve", "gd", "pose", "travel")
    clips: list[dict] = []
    for k, run in enumerate(runs):
        for r in csv.DictReader(open(Path(run) / "per_clip.csv")):
            if r["group"] != "generated" and r["split"] == "val_unseen":
                clips.append(r)
            elif r["group"] == "generated" and k == 0:
                clips.append({**r, "group": f"generated {r['split']}"})
    heads = {k: h for h, k in COLUMNS}
    out = []
    for w in sorted({int(r["window"]) for r in clips}):
        lines = [
            "| clips | model | n | " + " | ".join(heads[k] for k in keep) + " |",
            "|---|---|---:|" + "---:|" * len(keep),
        ]
        order = [g for g in GROUPS if g != "generated"] + ["generated val_seen", "generated val_unseen"]
        real = [g for g in order if not g.startswith("generated")]
        for label, groups in [("real rigs, all", real), *((g, [g]) for g in order)]:
            for model in ("cvae", *BASELINES):
                sel = [r for r in clips if int(r["window"]) == w and r["group"] in groups and r["model"] == model]
                if not sel:
                    continue
                vals = " | ".join(f"{np.mean([float(r[k]) for r in sel]):.{2 if k != 'gd' else 3}f}" for k in keep)
                name = f"real {label}" if not label.startswith(("generated", "real")) else label
                lines.append(f"| {name} | {model} | {len(sel)} | {vals} |")
        out.append(f"Window {w}:\n\n" + "\n".join(lines))
    return "\n\n".join(out)


def motion_summary(clip) -> dict[str, float]:
    """What a retargeted clip does, in its stored space (metres): root travel, mean joint speed (m/frame), the
    lowest joint's height over the clip against the rest pose's lowest joint (the ground the rig stands on) and
    the share of frames whose lowest joint is more than 1 % of the rest extent below it."""
    import torch

    from topocap_model import kinematics as K

    s, m = clip.skeleton, clip.motion
    as_t = lambda x: torch.as_tensor(np.array(x, np.float32))[None]  # noqa: E731
    par = torch.as_tensor(s.parents.astype(np.int64))[None]
    _, pos = K.forward_doubling(
        par, as_t(s.rest_rotations), as_t(s.rest_positions), as_t(m.rotations), as_t(m.offsets)
    )
    pos = pos[0].numpy()  # (T, J, 3)
    rest = np.asarray(s.rest_positions)
    extent = float(np.ptp(rest, axis=0).max())
    ground = float(rest[:, 1].min())
    low = pos[:, :, 1].min(1)  # (T,)
    return {
        "frames": int(len(pos)),
        "travel_m": float(np.linalg.norm(pos[-1, 0] - pos[0, 0])),
        "joint_speed_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=-1).mean()) if len(pos) > 1 else 0.0,
        "lowest_below_ground_m": float(ground - low.min()),
        "frames_below_ground": float(np.mean(low < ground - 0.01 * extent)),
    }


def side_by_side(renders: list[str | os.PathLike], out: str | os.PathLike) -> Path:
    """One PNG of the frames of ``mobjaverse render`` clip folders, a row per folder (frames in time order)."""
    from PIL import Image

    rows = []
    for folder in renders:
        frames = sorted(Path(folder).glob("*/frames/v0_f*.png"), key=lambda p: int(p.stem.split("_f")[-1]))
        if not frames:
            raise ValueError(f"{folder}: no rendered frames (frames/v0_f*.png of a `mobjaverse render` output)")
        rows.append([Image.open(f).convert("RGB") for f in frames])
    w, h = rows[0][0].size
    sheet = Image.new("RGB", (w * max(len(r) for r in rows), h * len(rows)), "white")
    for i, row in enumerate(rows):
        for k, im in enumerate(row):
            sheet.paste(im.resize((w, h)), (k * w, i * h))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="tables and figures of the real-rig runs")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("table", help="the table over the folds of `experiments.cpu_recipe --curated` runs")
    t.add_argument("runs", nargs="+", help="the folds' --out folders")
    s = sub.add_parser("sheet", help="rendered clips side by side, a row per `mobjaverse render` output folder")
    s.add_argument("renders", nargs="+")
    s.add_argument("--out", required=True, help="PNG to write")
    a = p.parse_args(argv)
    if a.command == "table":
        print(summarise(a.runs))
    else:
        print(side_by_side(a.renders, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

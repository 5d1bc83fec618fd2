"""Generated ingest folders with the defects the curation stages exist for.

:func:`make_dataset` writes ``clips/`` and ``assets/`` like ``mobjaverse ingest`` does, from :mod:`.clips` rigs,
and mixes in: pseudo-root chains above the real root, zero-weight leaves and control-bone chains, static segments
and fully static clips, exact duplicates, quaternions with small drift (renormalised) or garbage norms, too many
joints, cycles, several roots, NaN values and skeleton-only clips. Everything is deterministic for the seed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import quat, records
from ..data import Asset, Clip, Motion, Skeleton, Skin
from ..shards import ShardWriter
from . import clips


def add_pseudo_roots(clip: Clip, asset: Asset | None, count: int, rng: np.random.Generator):
    """Put a chain of ``count`` constant, unskinned, single-child nodes above the root."""
    s, m = clip.skeleton, clip.motion
    j, t = s.num_joints, m.num_frames
    parents = np.concatenate([np.arange(-1, count - 1), np.where(s.parents < 0, count - 1, s.parents + count)])
    extra_rot = quat.normalize(rng.normal(size=(count, 4)))
    extra_pos = s.rest_positions[0] + rng.normal(size=(count, 3)) * 0.2
    skel = Skeleton(
        parents, np.concatenate([extra_rot, s.rest_rotations]), np.concatenate([extra_pos, s.rest_positions])
    )
    const_r = np.broadcast_to(quat.normalize(rng.normal(size=(1, count, 4)) * [4, 1, 1, 1]), (t, count, 4))
    const_o = np.broadcast_to(rng.normal(size=(1, count, 3)) * 0.1, (t, count, 3))
    motion = Motion(
        m.fps, np.concatenate([const_r, m.rotations], axis=1), np.concatenate([const_o, m.offsets], axis=1)
    )
    w = np.concatenate([np.zeros(count, np.float32), clip.joint_skin_weight])
    out = clip.replace(skeleton=skel, motion=motion, joint_skin_weight=w)
    return out, None if asset is None else _reindex_asset(asset, skel, np.arange(j) + count)


def add_zero_weight_leaves(clip: Clip, asset: Asset | None, count: int, rng: np.random.Generator, chain: int = 2):
    """Append ``count`` unskinned leaves (each a chain of ``chain`` joints, like control bones) with motion."""
    s, m = clip.skeleton, clip.motion
    parents, pos, rot = list(s.parents), list(s.rest_positions), list(s.rest_rotations)
    for _ in range(count):
        p = int(rng.integers(0, len(parents)))
        for _ in range(chain):
            parents.append(p)
            pos.append(pos[p] + rng.normal(size=3) * 0.05)
            rot.append(quat.normalize(rng.normal(size=4)))
            p = len(parents) - 1
    n = len(parents) - s.num_joints
    skel = Skeleton(np.array(parents), np.array(rot), np.array(pos))
    extra = clips.random_motion(skel, m.num_frames, rng, fps=m.fps, root_motion=False)
    motion = Motion(
        m.fps,
        np.concatenate([m.rotations, extra.rotations[:, -n:]], axis=1),
        np.concatenate([m.offsets, extra.offsets[:, -n:]], axis=1),
    )
    w = np.concatenate([clip.joint_skin_weight, np.zeros(n, np.float32)])
    out = clip.replace(skeleton=skel, motion=motion, joint_skin_weight=w)
    return out, None if asset is None else _reindex_asset(asset, skel, np.arange(s.num_joints))


def _reindex_asset(asset: Asset, skel: Skeleton, new_index: np.ndarray) -> Asset:
    skin = Skin(new_index[asset.skin.joints], asset.skin.weights, skel.num_joints)
    return Asset(asset.asset_id, skel, asset.provenance, asset.mesh, skin)


def hold_frames(clip: Clip, start: int, stop: int) -> Clip:
    """Freeze the pose of frame ``start`` over ``[start, stop)`` (a static segment)."""
    r, o = np.array(clip.motion.rotations), np.array(clip.motion.offsets)
    r[start:stop] = r[start]
    o[start:stop] = o[start]
    return clip.replace(motion=Motion(clip.motion.fps, r, o))


def with_ids(clip: Clip, asset: Asset | None, index: int):
    aid = f"fixture{index:08d}"
    c = clip.replace(clip_id=f"{aid}/0000", asset_id=aid)
    a = None if asset is None else Asset(aid, asset.skeleton, asset.provenance, asset.mesh, asset.skin)
    return c, a


def _scale_blob(row: dict, column: str, factor: float, joint: int = 0) -> None:
    a = records.decode_array(row, column).copy()
    a[..., joint, :] *= factor
    row[column] = a.astype("<f4").tobytes()


KINDS = (
    "plain",
    "duplicate",
    "pseudo_root",
    "control_bones",
    "static_segment",
    "static",
    "drift",
    "garbage_quat",
    "too_many_joints",
    "cycle",
    "two_roots",
    "nan",
    "skeleton_only",
    "both",
)


def make_dataset(
    root: str | os.PathLike,
    num_clips: int = 40,
    num_joints: int = 16,
    num_frames: int = 48,
    seed: int = 0,
    defects: bool = True,
    clips_per_shard: int = 1000,
    row_group_rows: int = 8,
    with_assets: bool = True,
) -> dict[str, str]:
    """Write an ingest-like folder; returns ``clip_id -> kind`` (see :data:`KINDS`) of what was written."""
    root = Path(root)
    kinds: dict[str, str] = {}
    rng = np.random.default_rng(seed)
    clip_writer = assets = None
    shard = -1
    previous: tuple[Clip, Asset | None] | None = None
    for i in range(num_clips):
        if i // clips_per_shard != shard:
            if clip_writer is not None:
                clip_writer.close()
            shard = i // clips_per_shard
            clip_writer = ShardWriter(root, "clips", prefix=f"part-{shard:03d}", max_row_group_rows=row_group_rows)
        if assets is None and with_assets:
            assets = ShardWriter(root, "assets", prefix="part", max_row_group_rows=row_group_rows)
        kind = KINDS[i % len(KINDS)] if defects else "plain"
        j = 140 if kind == "too_many_joints" else num_joints
        clip = clips.make_clip(i, num_joints=j, num_frames=num_frames, seed=seed, skinned=kind != "skeleton_only")
        asset = clips.make_asset(clip) if kind != "skeleton_only" else None
        if kind in ("pseudo_root", "both"):
            clip, asset = add_pseudo_roots(clip, asset, 2, rng)
        if kind in ("control_bones", "both"):
            clip, asset = add_zero_weight_leaves(clip, asset, 3, rng)
        if kind == "static_segment":
            clip = hold_frames(clip, num_frames // 4, 3 * num_frames // 4)
        if kind == "static":
            clip = hold_frames(clip, 0, num_frames)
        if kind == "duplicate" and previous is not None:
            clip, asset = with_ids(*previous, i)
        row = records.clip_to_row(clip)
        if kind == "drift":
            _scale_blob(row, "rotations", 1.004)
        elif kind == "garbage_quat":
            _scale_blob(row, "rotations", 1.8, joint=1)
        elif kind == "cycle":
            row["parents"] = [-1, 2, 1] + row["parents"][3:]
        elif kind == "two_roots":
            row["parents"] = row["parents"][:3] + [-1] + row["parents"][4:]
        elif kind == "nan":
            o = records.decode_array(row, "offsets").copy()
            o[1, 2, 0] = np.nan
            row["offsets"] = o.astype("<f4").tobytes()
        clip_writer.write(row)
        if asset is not None and assets is not None:
            assets.write(records.asset_to_row(asset))
        kinds[clip.clip_id] = kind
        previous = (clip, asset)
    if clip_writer is not None:
        clip_writer.close()
    if assets is not None:
        assets.close()
    return kinds

"""A generated shard folder with several topologies and a seen/unseen split, for demos, tests and experiments.

Clips of ``seen`` topologies go to ``train`` and (a few) to ``val_seen``; every clip of the ``unseen``
topologies goes to ``val_unseen``. Topologies are stylised creatures (:func:`mobjaverse.synthetic.creature_parents`)
with different numbers of legs, spine, tail and head joints.

:func:`add_real_clips` adds the animated real assets of a folder (``../shared/assets``), read with
:func:`mobjaverse.readers.read_file` (ingested as is, not curated), cut into windows of at most
``chunk`` frames, with a deterministic split: every third real topology (by topology hash) is unseen;
for the others the last window of each clip goes to ``val_seen`` when the clip has several.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from mobjaverse import synthetic
from mobjaverse.records import clip_to_row
from mobjaverse.shards import ShardWriter

log = logging.getLogger(__name__)

SEEN = ((2, 4, 3, 0, 2), (4, 4, 3, 2, 2), (6, 5, 2, 0, 1), (0, 8, 0, 0, 2), (4, 3, 2, 4, 1))
UNSEEN = ((2, 5, 2, 3, 1), (8, 5, 2, 0, 1))


def write_dataset(
    root: str | os.PathLike,
    clips_per_topology: int = 8,
    frames: int = 48,
    val_per_seen: int = 1,
    seed: int = 0,
    seen=SEEN,
    unseen=UNSEEN,
    real_assets: str | os.PathLike | None = None,
    travel: float = 1.0,
) -> Path:
    """Write ``root/clips/*.parquet`` (plus windows of the real clips under ``real_assets``) and return ``root``.

    ``travel`` scales each generated clip's root travel (its root offsets' displacement from the first frame):
    the generator's creatures cross about their own size in 16 frames where curated real clips move a tenth of
    that (``python -m experiments.cpu_recipe --curated`` prints both), so a corpus meant to sit beside real clips
    takes a travel well below 1 (walks nearly in place)."""
    root = Path(root)
    k = 0
    with ShardWriter(root, "clips", prefix="synthetic") as w:
        for group, topo in [("seen", t) for t in seen] + [("unseen", t) for t in unseen]:
            legs, spine, leg_len, tail, head = topo
            parents = synthetic.creature_parents(legs, spine=spine, leg_len=leg_len, tail=tail, head=head)
            for c in range(clips_per_topology):
                clip = synthetic.make_clip(
                    k,
                    num_frames=frames,
                    seed=seed,
                    parents=parents,
                    category=synthetic.CATEGORIES[k % len(synthetic.CATEGORIES)],
                )
                split = "val_unseen" if group == "unseen" else ("val_seen" if c < val_per_seen else "train")
                if travel != 1.0:
                    clip = _scale_travel(clip, travel)
                w.write(clip_to_row(clip.replace(meta_update={"split": split})))
                k += 1
        if real_assets is not None:
            log.info("real clips per split: %s", add_real_clips(w, real_assets))
    return root


def add_real_clips(
    writer: ShardWriter, assets: str | os.PathLike, fps: float = 30.0, chunk: int = 64, min_frames: int = 16
) -> dict[str, int]:
    """Write windows of the real clips under ``assets`` to ``writer``; returns clips written per split."""
    from mobjaverse.readers import read_file
    from mobjaverse.readers.base import IngestError

    clips = []
    for path in sorted(Path(assets).rglob("*")):
        if not path.is_file() or path.suffix.lower() not in (
            ".bvh",
            ".glb",
            ".gltf",
            ".fbx",
            ".usda",
            ".usdc",
            ".usd",
        ):
            continue
        try:
            clips += [c for c in read_file(path, fps=fps).clips if c.motion.num_frames >= min_frames]
        except (IngestError, ValueError) as e:
            log.info("skipping %s: %s", path, e)
    topologies = sorted({c.skeleton.topology_hash for c in clips})
    unseen = set(topologies[2::3])
    counts: dict[str, int] = {}
    for c in clips:
        t = c.motion.num_frames
        starts = list(range(0, max(1, t - min_frames + 1), chunk))
        for k, a in enumerate(starts):
            b = min(t, a + chunk)
            if c.skeleton.topology_hash in unseen:
                split = "val_unseen"
            else:
                split = "val_seen" if len(starts) > 1 and k == len(starts) - 1 else "train"
            writer.write(clip_to_row(_window_of(c, k, a, b, {"split": split})))
            counts[split] = counts.get(split, 0) + 1
    return counts


def write_more_of_topologies(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    clips_per_topology: int,
    frames: int | None = None,
    seed: int = 1000,
) -> int:
    """Write ``dst/clips``: ``clips_per_topology`` generated clips (split ``train``) of every tree of ``src``'s
    training clips, with rest poses and motions drawn afresh from ``seed`` (:func:`mobjaverse.synthetic.make_clip`
    on the tree's parents), ``frames`` long (None: as long as the tree's first training clip); returns how many
    were written.

    More training data of the topologies a model already trains on, for the flow model's videos, where a
    rendered clip costs a fraction of a second. ``src``'s own clips are not touched, so its held-out splits stay
    what they were. The source's rest poses are not kept (the generator draws its own), so for a folder of
    generated creatures the new clips come from the same distribution, and for real rigs they are creatures
    with the rigs' trees.
    """
    from mobjaverse.records import row_to_clip
    from mobjaverse.shards import ShardReader

    if clips_per_topology < 1:
        raise ValueError(f"clips_per_topology must be positive, got {clips_per_topology}")
    reader = ShardReader(src, "clips", cache_dir=None)
    trees: dict[str, tuple[np.ndarray, int]] = {}
    for i, split in enumerate(reader.read_column("split").to_pylist()):
        if split in (None, "train"):
            clip = row_to_clip(reader.row(i))
            trees.setdefault(clip.skeleton.topology_hash, (clip.skeleton.parents, clip.motion.num_frames))
    k = 0
    with ShardWriter(dst, "clips", prefix="more") as w:
        for _, (parents, length) in sorted(trees.items()):
            for _ in range(clips_per_topology):
                clip = synthetic.make_clip(
                    k,
                    num_frames=frames or length,
                    seed=seed,
                    parents=parents,
                    category=synthetic.CATEGORIES[k % len(synthetic.CATEGORIES)],
                )
                w.write(clip_to_row(clip.replace(meta_update={"split": "train"})))
                k += 1
    return k


def _scale_travel(clip, factor: float):
    """``clip`` with its root offsets' displacement from the first frame scaled by ``factor``."""
    from mobjaverse.data import Motion

    m = clip.motion
    off = np.array(m.offsets, copy=True)
    off[:, 0] = off[:1, 0] + factor * (off[:, 0] - off[:1, 0])
    return clip.replace(motion=Motion(m.fps, m.rotations, off.astype(m.offsets.dtype)))


def _window_of(clip, k: int, a: int, b: int, meta_update: dict | None = None):
    """Frames ``a:b`` of ``clip`` as its ``k``-th window clip ``<clip_id>-w<k>``."""
    from mobjaverse.data import Motion

    m = clip.motion
    return clip.replace(
        clip_id=f"{clip.clip_id}-w{k:03d}",
        motion=Motion(m.fps, m.rotations[a:b], m.offsets[a:b]),
        meta_update=meta_update,
    )


def cut_into_windows(src: str | os.PathLike, dst: str | os.PathLike, frames: int) -> int:
    """Write the clips of ``src`` to ``dst`` cut into clips of ``frames`` frames; returns how many were written.

    Training clips (and clips without a split) give every whole window (``<clip_id>-w000``, ``-w001``, ...,
    the remainder dropped; a shorter clip is kept whole); held-out clips give their first window only, the
    window the evaluation reads, so that a table on ``dst`` is measured on the same motion as one on ``src``.
    Rendering ``dst`` frames every video on its window (``topocap render-videos`` fits the camera to the
    clip), so a creature that travels far in its whole clip is not drawn a few pixels tall.
    """
    from mobjaverse.records import row_to_clip
    from mobjaverse.shards import ShardReader

    if frames < 1:
        raise ValueError(f"frames must be positive, got {frames}")
    reader = ShardReader(src, "clips", cache_dir=None)
    n = 0
    with ShardWriter(dst, "clips", prefix="windows") as w:
        for i in range(len(reader)):
            clip = row_to_clip(reader.row(i))
            t = clip.motion.num_frames
            held_out = clip.meta.get("split") not in (None, "train")
            for k in range(1 if held_out or t <= frames else t // frames):
                w.write(clip_to_row(_window_of(clip, k, k * frames, (k + 1) * frames)))
                n += 1
    return n


def write_unsplit(root: str | os.PathLike, n: int = 6, frames: int = 24, seed: int = 0) -> Path:
    """Clips without a split (the split stage has not run)."""
    rng = np.random.default_rng(seed)
    with ShardWriter(root, "clips", prefix="synthetic") as w:
        for i in range(n):
            clip = synthetic.make_clip(i, num_joints=int(rng.integers(4, 12)), num_frames=frames, seed=seed)
            w.write(clip_to_row(clip))
    return Path(root)

"""Generated clip folders for the model: several topologies with a seen/unseen split, clips without a split, and
more clips of the trees a folder trains on.

:func:`write_dataset` writes clips of stylised creatures (:func:`.clips.creature_parents`) with different numbers
of legs, spine, tail and head joints: clips of the :data:`SEEN` topologies go to ``train`` and (a few) to
``val_seen``; every clip of the :data:`UNSEEN` topologies goes to ``val_unseen``. :func:`write_unsplit` writes
random trees without a split (the split stage has not run); :func:`write_more_of_topologies` draws new clips on
the trees of a folder's training clips. Everything is deterministic for the seed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mobjaverse_schemas import CATEGORIES

from ..data import Clip, Motion
from ..records import clip_to_row, row_to_clip
from ..shards import ShardReader, ShardWriter
from . import clips

#: (legs, spine, leg_len, tail, head) of the creatures of the training topologies
SEEN = ((2, 4, 3, 0, 2), (4, 4, 3, 2, 2), (6, 5, 2, 0, 1), (0, 8, 0, 0, 2), (4, 3, 2, 4, 1))
#: (legs, spine, leg_len, tail, head) of the held-out topologies
UNSEEN = ((2, 5, 2, 3, 1), (8, 5, 2, 0, 1))
#: the shard prefix of the clips :func:`write_dataset` and :func:`write_unsplit` write
PREFIX = "synthetic"


def write_dataset(root: str | os.PathLike, **options) -> Path:
    """Write ``root/clips/*.parquet`` (``options``: the keyword arguments of :func:`write_topologies`) and return
    ``root``."""
    with ShardWriter(root, "clips", prefix=PREFIX) as w:
        write_topologies(w, **options)
    return Path(root)


def write_topologies(
    writer: ShardWriter,
    clips_per_topology: int = 8,
    frames: int = 48,
    val_per_seen: int = 1,
    seed: int = 0,
    seen=SEEN,
    unseen=UNSEEN,
    travel: float = 1.0,
) -> int:
    """Write ``clips_per_topology`` clips of ``frames`` frames of every topology to ``writer``; returns how many.

    Args:
        writer: an open clip shard writer.
        clips_per_topology: clips per topology, each with its own rest pose and motion.
        frames: frames per clip.
        val_per_seen: the first clips of each seen topology that go to ``val_seen`` (the rest go to ``train``).
        seed: the generator's seed.
        seen: ``(legs, spine, leg_len, tail, head)`` of the training topologies.
        unseen: the same for the held-out (``val_unseen``) topologies.
        travel: scales each clip's root travel (its root offsets' displacement from the first frame): the
            creatures cross about their own size in 16 frames where curated real clips move a tenth of that,
            so a corpus meant to sit beside real clips takes a travel well below 1 (walks nearly in place).
    """
    k = 0
    for group, topo in [("seen", t) for t in seen] + [("unseen", t) for t in unseen]:
        legs, spine, leg_len, tail, head = topo
        parents = clips.creature_parents(legs, spine=spine, leg_len=leg_len, tail=tail, head=head)
        for c in range(clips_per_topology):
            clip = clips.make_clip(
                k, num_frames=frames, seed=seed, parents=parents, category=CATEGORIES[k % len(CATEGORIES)]
            )
            split = "val_unseen" if group == "unseen" else ("val_seen" if c < val_per_seen else "train")
            if travel != 1.0:
                clip = _scale_travel(clip, travel)
            writer.write(clip_to_row(clip.replace(meta_update={"split": split})))
            k += 1
    return k


def write_unsplit(root: str | os.PathLike, n: int = 6, frames: int = 24, seed: int = 0) -> Path:
    """Write ``n`` clips of random trees of 4 to 11 joints without a split (the split stage has not run) to
    ``root/clips`` and return ``root``."""
    rng = np.random.default_rng(seed)
    with ShardWriter(root, "clips", prefix=PREFIX) as w:
        for i in range(n):
            clip = clips.make_clip(i, num_joints=int(rng.integers(4, 12)), num_frames=frames, seed=seed)
            w.write(clip_to_row(clip))
    return Path(root)


def write_more_of_topologies(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    clips_per_topology: int,
    frames: int | None = None,
    seed: int = 1000,
) -> int:
    """Write ``dst/clips``: ``clips_per_topology`` generated clips (split ``train``) of every tree of ``src``'s
    training clips, with rest poses and motions drawn afresh from ``seed`` (:func:`.clips.make_clip` on the
    tree's parents), ``frames`` long (None: as long as the tree's first training clip); returns how many were
    written.

    More training data of the topologies a model already trains on. ``src``'s own clips are not touched, so its
    held-out splits stay what they were. The source's rest poses are not kept (the generator draws its own), so
    for a folder of generated creatures the new clips come from the same distribution, and for real rigs they
    are creatures with the rigs' trees.
    """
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
                clip = clips.make_clip(
                    k,
                    num_frames=frames or length,
                    seed=seed,
                    parents=parents,
                    category=CATEGORIES[k % len(CATEGORIES)],
                )
                w.write(clip_to_row(clip.replace(meta_update={"split": "train"})))
                k += 1
    return k


def _scale_travel(clip: Clip, factor: float) -> Clip:
    """``clip`` with its root offsets' displacement from the first frame scaled by ``factor``."""
    m = clip.motion
    off = np.array(m.offsets, copy=True)
    off[:, 0] = off[:1, 0] + factor * (off[:, 0] - off[:1, 0])
    return clip.replace(motion=Motion(m.fps, m.rotations, off.astype(m.offsets.dtype)))

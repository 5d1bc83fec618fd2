"""PyTorch access to a shard folder: fixed-length clip windows, a padding collate, and a loader.

An item is one window of one clip; :func:`collate` pads joints to the batch's largest skeleton and frames
to the window length and returns the batch contract below (also in docs/dataset.md), which the TopoCap
model consumes:

=====================  ==================  =========================================================
key                    dtype, shape        meaning
=====================  ==================  =========================================================
``rotations``          float32 (B,T,J,4)   local rotations (w, x, y, z); identity in padding
``offsets``            float32 (B,T,J,3)   elastic offsets; zero in padding
``rest_rotations``     float32 (B,J,4)     rest global orientations m; identity in padding
``rest_positions``     float32 (B,J,3)     rest global positions p; zero in padding
``parents``            int64 (B,J)         parent index; -1 for the root and for padded joints
``joint_mask``         bool (B,J)          True for real joints
``frame_mask``         bool (B,T)          True for real frames
``neighbour_mask``     bool (B,J,J)        [b,i,k]: k is i, i's parent or a child of i (real joints);
                                           a padded joint sees only itself, so no row is all False
``depth``              int64 (B,J)         tree depth, root 0 (0 in padding)
``joint_skin_weight``  float32 (B,J)       total skin weight per joint (0 in padding)
``num_joints``         int64 (B,)          real joints
``num_frames``         int64 (B,)          real frames in the window
``fps``                float32 (B,)        frame rate
``start``              int64 (B,)          first source frame of the window
``clip_id``            list[str]
``topology_hash``      list[str]
=====================  ==================  =========================================================

Random crops (and the augmentation of :mod:`mobjaverse.augment`, when asked for) are deterministic per
``(seed, epoch, index)`` whichever worker loads the item; the epoch lives in shared memory, so
:meth:`ClipWindowDataset.set_epoch` reaches persistent workers too.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler

from .augment import MotionAugment, resample_window
from .sampler import TopologyBalancedSampler
from .shards import ShardReader
from .topology import joint_depths

#: Columns an item needs; others named in ``columns=`` are passed through under ``extra``.
ITEM_COLUMNS = (
    "clip_id",
    "fps",
    "num_frames",
    "num_joints",
    "parents",
    "rest_positions",
    "rest_rotations",
    "rotations",
    "offsets",
    "joint_skin_weight",
    "topology_hash",
)

__all__ = ["ClipWindowDataset", "TopologyBalancedSampler", "collate", "epoch_draws", "make_loader", "ITEM_COLUMNS"]


class ClipWindowDataset(Dataset):
    """Map-style dataset over the clip table of a shard folder; item ``i`` is a window of one clip.

    Args:
        root: dataset folder (holding ``clips/``), or its URL (``s3://``, ``gs://``, ``hf://``, ``memory://``,
            ``file://``; remote shards are served from the local memory-mapped cache).
        window: frames per item. Longer clips are cropped (randomly when ``random_crop``, else from the
            first frame); shorter clips are padded by :func:`collate` and flagged in ``frame_mask``.
            None keeps whole clips (collate then pads to the longest clip of the batch).
        split: keep only clips whose ``split`` column equals this (or is one of these); None keeps all.
        random_crop: random window start per ``(seed, epoch, index)``; otherwise start at frame 0.
        seed: seed of the crops.
        min_frames: drop clips with fewer frames.
        columns: further clip-table columns to return under ``item["extra"]`` (e.g. ``["category"]``).
        cache_dir: the reader's memory-mapped Arrow cache (see :class:`mobjaverse.shards.ShardReader`):
            ``"auto"`` (default, ``<root>/.cache``), a folder, or None to read Parquet directly.
        augment: a :class:`mobjaverse.augment.MotionAugment` (mirror, turn of heading, playback speed, pruned
            leaves, a grafted limb) drawn per ``(seed, epoch, index)``; None (default) returns the clips as
            stored. With a speed change the window is resampled (``start`` is then the first source frame it
            reads from); a tree change gives the item its new ``parents``, ``depth`` and ``topology_hash``.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        window: int | None = 64,
        split: str | Sequence[str] | None = None,
        random_crop: bool = True,
        seed: int = 0,
        min_frames: int = 1,
        columns: Sequence[str] = (),
        cache_dir: str | os.PathLike | None = "auto",
        augment: MotionAugment | None = None,
    ):
        if window is not None and window < 1:
            raise ValueError(f"window must be positive or None, got {window}")
        self.root = root
        self.window = window
        self.random_crop = random_crop
        self.seed = int(seed)
        self.augment = augment if augment is not None and augment.active else None
        self.extra_columns = [c for c in columns if c not in ITEM_COLUMNS]
        self.reader = ShardReader(root, "clips", columns=[*ITEM_COLUMNS, *self.extra_columns], cache_dir=cache_dir)
        num_frames = self.reader.read_column("num_frames").to_numpy()
        keep = num_frames >= min_frames
        if split is not None:
            wanted = {split} if isinstance(split, str) else set(split)
            splits = self.reader.read_column("split").to_pylist()
            keep &= np.fromiter((s in wanted for s in splits), dtype=bool, count=len(splits))
        self.indices = np.nonzero(keep)[0].astype(np.int64)
        topo = self.reader.read_column("topology_hash").to_numpy(zero_copy_only=False)
        self.topology_hashes: list[str] = [str(t) for t in topo[self.indices]]
        self.num_frames = num_frames[self.indices]
        # Shared memory, so that set_epoch in the main process reaches (persistent) workers.
        self._epoch = torch.zeros((), dtype=torch.int64).share_memory_()
        self._depths: dict[bytes, np.ndarray] = {}  # tree depths by parent array: skeletons repeat

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def epoch(self) -> int:
        return int(self._epoch.item())

    def set_epoch(self, epoch: int) -> None:
        """Change the crops of every item (call once per epoch, before iterating)."""
        self._epoch.fill_(int(epoch))

    def _load_row(self, position: int) -> dict[str, Any]:
        """The decoded clip-table row at reader position ``position`` (a hook for other backings)."""
        return self.reader.row(position)

    def __getitem__(self, i: int) -> dict[str, Any]:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"index {i} out of range for {n} clips")
        i = int(i) % n
        row = self._load_row(int(self.indices[i]))
        t = int(row["num_frames"])
        w = t if self.window is None else self.window
        aug = self.augment
        aug_rng = None if aug is None else np.random.default_rng([self.seed, self.epoch, i, 1])
        speed = 1.0 if aug is None else aug.draw_speed(aug_rng)
        if speed != 1.0:
            first, speed, frames = aug.crop(t, w, speed, aug_rng, self.random_crop)
            rotations, offsets = resample_window(row["rotations"], row["offsets"], first, speed, frames)
            start = int(first)
        else:
            start = 0
            if t > w and self.random_crop:
                rng = np.random.default_rng([self.seed, self.epoch, i])
                start = int(rng.integers(0, t - w + 1))
            end = min(t, start + w)
            rotations, offsets = row["rotations"][start:end], row["offsets"][start:end]
        item = {
            "rotations": rotations,
            "offsets": offsets,
            "rest_rotations": row["rest_rotations"],
            "rest_positions": row["rest_positions"],
            "parents": np.asarray(row["parents"], dtype=np.int64),
            "joint_skin_weight": row["joint_skin_weight"],
            "fps": float(row["fps"]),
            "start": start,
            "window": w,
            "clip_id": row["clip_id"],
            "topology_hash": row["topology_hash"],
        }
        if aug is not None:
            item = aug.apply(item, aug_rng)
        item["depth"] = self._depth_of(item["parents"])  # after augmentation: of the tree the item has
        if self.extra_columns:
            item["extra"] = {c: row.get(c) for c in self.extra_columns}
        return item

    def _depth_of(self, parents: np.ndarray) -> np.ndarray:
        """Tree depths of ``parents``, cached by parent array (skeletons, augmented ones too, repeat)."""
        key = parents.tobytes()
        depth = self._depths.get(key)
        if depth is None:
            depth = joint_depths(parents)
            if len(self._depths) < 100_000:
                self._depths[key] = depth
        return depth


def _zeros(shape: tuple[int, ...], dtype: torch.dtype, shared: bool) -> tuple[torch.Tensor, np.ndarray]:
    """A zero tensor and its numpy view; in shared memory inside a DataLoader worker.

    A worker's batch crosses to the main process through shared memory; allocating it there directly
    saves copying it over (for a batch of 64 windows of 128 joints, about 9 ms of a worker's time).
    New shared memory is a fresh file mapping, zero-filled by the kernel (no pass over it here).
    """
    if shared:
        t = torch.empty(0, dtype=dtype)
        t.set_(t.untyped_storage()._new_shared(int(np.prod(shape)) * t.element_size()), 0, shape)  # as default_collate
    else:
        t = torch.zeros(shape, dtype=dtype)
    return t, t.numpy()


def collate(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pad a list of :class:`ClipWindowDataset` items into the batch contract (module docstring)."""
    b = len(items)
    if b == 0:
        raise ValueError("cannot collate an empty batch")
    nj = np.array([len(it["parents"]) for it in items], dtype=np.int64)
    nf = np.array([len(it["rotations"]) for it in items], dtype=np.int64)
    jmax = int(nj.max())
    tmax = max(int(nf.max()), max(int(it.get("window", 0)) for it in items))
    shared = torch.utils.data.get_worker_info() is not None
    rot_t, rot = _zeros((b, tmax, jmax, 4), torch.float32, shared)
    off_t, off = _zeros((b, tmax, jmax, 3), torch.float32, shared)
    nb_t, neighbour = _zeros((b, jmax, jmax), torch.bool, shared)
    rot[..., 0] = 1
    rest_rot = np.zeros((b, jmax, 4), np.float32)
    rest_rot[..., 0] = 1
    rest_pos = np.zeros((b, jmax, 3), np.float32)
    parents = np.full((b, jmax), -1, np.int64)
    depth = np.zeros((b, jmax), np.int64)
    skin = np.zeros((b, jmax), np.float32)
    diag = np.arange(jmax)
    neighbour[:, diag, diag] = True
    for k, it in enumerate(items):
        j, t = int(nj[k]), int(nf[k])
        rot[k, :t, :j] = it["rotations"]
        off[k, :t, :j] = it["offsets"]
        rest_rot[k, :j] = it["rest_rotations"]
        rest_pos[k, :j] = it["rest_positions"]
        parents[k, :j] = it["parents"]
        depth[k, :j] = it["depth"]
        skin[k, :j] = it["joint_skin_weight"]
        child = np.arange(1, j)
        par = parents[k, 1:j]
        neighbour[k, child, par] = True
        neighbour[k, par, child] = True
    out = {
        "rotations": rot_t,
        "offsets": off_t,
        "rest_rotations": torch.from_numpy(rest_rot),
        "rest_positions": torch.from_numpy(rest_pos),
        "parents": torch.from_numpy(parents),
        "joint_mask": torch.from_numpy(diag[None, :] < nj[:, None]),
        "frame_mask": torch.from_numpy(np.arange(tmax)[None, :] < nf[:, None]),
        "neighbour_mask": nb_t,
        "depth": torch.from_numpy(depth),
        "joint_skin_weight": torch.from_numpy(skin),
        "num_joints": torch.from_numpy(nj),
        "num_frames": torch.from_numpy(nf),
        "fps": torch.tensor([float(it["fps"]) for it in items], dtype=torch.float32),
        "start": torch.tensor([int(it["start"]) for it in items], dtype=torch.int64),
        "clip_id": [it["clip_id"] for it in items],
        "topology_hash": [it["topology_hash"] for it in items],
    }
    if "extra" in items[0]:
        out["extra"] = {c: [it["extra"][c] for it in items] for c in items[0]["extra"]}
    return out


def training_draws(num_items: int, batch_size: int, num_samples: int | None, whole_batches: bool) -> int | None:
    """``num_samples``, or with ``whole_batches`` :func:`epoch_draws` (a ValueError when both are given)."""
    if not whole_batches:
        return num_samples
    if num_samples is not None:
        raise ValueError("give num_samples or whole_batches, not both")
    return epoch_draws(num_items, batch_size)


def make_sampler(ds: Dataset, balanced: bool, seed: int, num_samples: int | None = None):
    """The loaders' sampler: :class:`TopologyBalancedSampler` (every topology equally often) or a seeded shuffle."""
    if balanced:
        return TopologyBalancedSampler(ds, num_samples=num_samples, seed=seed)
    return RandomSampler(ds, generator=torch.Generator().manual_seed(seed))


def epoch_draws(num_items: int, batch_size: int) -> int:
    """Items per training epoch of :func:`make_loader` ``(whole_batches=True)``: whole batches covering the
    dataset about once, at least one batch.

    Crops and augmentation are drawn per ``(seed, epoch, index)``, so an epoch that draws an index many times
    gives it the same window every time: an epoch of 1,000 batches over 55 clips trains on 55 windows for
    1,000 steps. An epoch of about one pass keeps the windows fresh (a clip drawn twice within it, with
    replacement, repeats its window).
    """
    b = max(1, int(batch_size))
    return max(b, (int(num_items) // b) * b)


def make_loader(
    root: str | os.PathLike,
    batch_size: int,
    window: int | None = 64,
    balanced: bool = True,
    num_workers: int = 0,
    split: str | Sequence[str] | None = None,
    seed: int = 0,
    num_samples: int | None = None,
    whole_batches: bool = False,
    **dataset_kw,
) -> DataLoader:
    """A DataLoader of collated windows over ``root``.

    Args:
        root: dataset folder.
        batch_size: clips per batch.
        window: frames per item (see :class:`ClipWindowDataset`).
        balanced: sample every topology equally (:class:`TopologyBalancedSampler`, with replacement);
            otherwise a plain shuffle.
        num_workers: DataLoader worker processes (each opens its own memory map).
        split: the clip table's ``split`` value(s) to keep.
        seed: seed of crops and sampling.
        num_samples: items per epoch for the balanced sampler (default: the dataset's length).
        whole_batches: an epoch of :func:`epoch_draws` items (about one pass, in full batches; for training
            loops that run many epochs); not with ``num_samples``.
        **dataset_kw: further :class:`ClipWindowDataset` arguments.
    """
    ds = ClipWindowDataset(root, window=window, split=split, seed=seed, **dataset_kw)
    if len(ds) == 0:
        raise ValueError(f"{root}: no clips (split={split!r})")
    num_samples = training_draws(len(ds), batch_size, num_samples, whole_batches)
    sampler = make_sampler(ds, balanced, seed, num_samples)
    return DataLoader(
        ds,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        collate_fn=collate,
        persistent_workers=num_workers > 0,
        drop_last=False,
    )

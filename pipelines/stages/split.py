"""Splits: train, val_seen and val_unseen, by topology (the paper's protocol), deterministic for a seed.

Validation takes ``val_fraction`` of the clips, half from topologies held out entirely (``val_unseen``:
no clip of that ``topology_hash`` is in train) and half from topologies that stay in train
(``val_seen``). With a seeded permutation of the sorted topology hashes, whole topologies go to
``val_unseen`` while they fit in its quota (so a dominant topology, the bipeds, is not held out whole);
then clips of the remaining topologies with at least two clips go to ``val_seen`` in a seeded order,
each topology keeping at least one training clip. ``min_per_split`` (default 1) makes a small dataset
still get one clip of each validation kind where possible. The result depends only on the clip ids and
topology hashes, not on their order in the shards.

Reason codes (every clip, as changes): ``split_train``, ``split_val_seen``, ``split_val_unseen``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from mobjaverse.data import Clip
from mobjaverse_schemas import TRAIN, VAL_SEEN, VAL_UNSEEN

from ..base import DatasetStage, DatasetView


def plan_split(ids: list[str], topologies: list[str], val_fraction: float, seed: int,
               min_per_split: int = 1) -> dict:  # fmt: skip
    """``{"val_unseen_topologies": [...], "val_seen": [...]}`` for clips ``ids`` with ``topologies``."""
    n = len(ids)
    n_val = math.floor(val_fraction * n + 0.5)
    n_unseen = max(n_val // 2, min_per_split)
    n_seen = max(n_val - n_val // 2, min_per_split)
    count = Counter(topologies)
    rng = np.random.default_rng(seed)
    topo_order = [sorted(count)[i] for i in rng.permutation(len(count))]
    unseen: list[str] = []
    left = min(n_unseen, n - 1)  # keep at least one training clip
    for t in topo_order:
        if 0 < count[t] <= left and len(unseen) < len(count) - 1:
            unseen.append(t)
            left -= count[t]
        if left <= 0:
            break
    unseen_set = set(unseen)
    candidates = sorted(i for i, t in zip(ids, topologies, strict=True) if t not in unseen_set and count[t] >= 2)
    topo_of = dict(zip(ids, topologies, strict=True))
    train_left = Counter(t for t in topologies if t not in unseen_set)
    seen: list[str] = []
    for k in rng.permutation(len(candidates)):
        if len(seen) >= n_seen:
            break
        cid = candidates[k]
        if train_left[topo_of[cid]] > 1:
            seen.append(cid)
            train_left[topo_of[cid]] -= 1
    return {"val_unseen_topologies": sorted(unseen), "val_seen": sorted(seen), "seed": seed,
            "clips": n, "val_unseen_clips": sum(count[t] for t in unseen)}  # fmt: skip


@dataclass
class Split(DatasetStage):
    """Assign ``train`` / ``val_seen`` / ``val_unseen`` (column ``split``).

    Attributes:
        val_fraction: share of clips in validation (both kinds together).
        seed: the split is a function of the clip ids, their topologies and this seed.
        min_per_split: at least this many clips per validation kind where the data allows.
    """

    name = "split"
    val_fraction: float = 0.05
    seed: int = 0
    min_per_split: int = 1

    def plan(self, view: DatasetView) -> dict:
        return plan_split(view.column("clip_id"), view.column("topology_hash"), self.val_fraction, self.seed,
                          self.min_per_split)  # fmt: skip

    def prepare(self, plan):
        self._unseen = set(plan["val_unseen_topologies"])
        self._seen = set(plan["val_seen"])

    def apply(self, clip: Clip):
        if clip.skeleton.topology_hash in self._unseen:
            split = VAL_UNSEEN
        elif clip.clip_id in self._seen:
            split = VAL_SEEN
        else:
            split = TRAIN
        return clip.replace(meta_update={"split": split}), f"split_{split}", split

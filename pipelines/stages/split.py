"""Splits: train, val_seen and val_unseen, by topology (the paper's protocol), deterministic for a seed.

Validation takes ``val_fraction`` of the clips, half from topologies held out entirely (``val_unseen``:
no clip of that ``topology_hash`` is in train) and half from topologies that stay in train
(``val_seen``). With a seeded permutation of the sorted topology hashes, whole topologies go to
``val_unseen`` while they fit in its quota (so a dominant topology, the bipeds, is not held out whole);
then clips of the remaining topologies with at least two clips go to ``val_seen`` in a seeded order,
each topology keeping at least one training clip. ``min_per_split`` (default 1) makes a small dataset
still get one clip of each validation kind where possible. The result depends only on the clip ids and
topology hashes, not on their order in the shards. The plan reads the two columns as Arrow arrays and
works on integer codes, so the driver holds some bytes per clip, not Python strings.

Reason codes (every clip, as changes): ``split_train``, ``split_val_seen``, ``split_val_unseen``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from mobjaverse.data import Clip
from mobjaverse.shards import system_memory_pool
from mobjaverse_schemas import TRAIN, VAL_SEEN, VAL_UNSEEN

from ..base import DatasetStage, DatasetView

log = logging.getLogger(__name__)


def _strings(values) -> pa.Array:
    """A list of str, an Arrow array or a chunked array, as one Arrow string array."""
    if isinstance(values, pa.ChunkedArray):
        return values.combine_chunks() if values.num_chunks else pa.array([], pa.string())
    return values if isinstance(values, pa.Array) else pa.array(values, pa.string())


def plan_split(ids, topologies, val_fraction: float, seed: int, min_per_split: int = 1) -> dict:
    """``{"val_unseen_topologies": [...], "val_seen": [...]}`` for clips ``ids`` with ``topologies``.

    ``ids`` and ``topologies`` are lists of str or Arrow (chunked) string arrays, one entry per clip. What is
    held per clip is compact: Arrow's strings, a topology code and a sort position; Python objects are made per
    topology and per validation clip only, so a plan over millions of clips stays small.
    """
    ids, topologies = _strings(ids), _strings(topologies)
    n = len(ids)
    n_val = math.floor(val_fraction * n + 0.5)
    n_unseen = max(n_val // 2, min_per_split)
    n_seen = max(n_val - n_val // 2, min_per_split)
    enc = pc.dictionary_encode(topologies)
    names = enc.dictionary.to_pylist()
    codes = enc.indices.to_numpy()
    sizes = np.bincount(codes, minlength=len(names)) if n else np.zeros(len(names), np.int64)
    count = dict(zip(names, sizes.tolist(), strict=True))
    code_of = {t: k for k, t in enumerate(names)}
    rng = np.random.default_rng(seed)
    by_name = sorted(count)
    topo_order = [by_name[i] for i in rng.permutation(len(count))]
    unseen: list[str] = []
    left = min(n_unseen, n - 1)  # keep at least one training clip
    for t in topo_order:
        if 0 < count[t] <= left and len(unseen) < len(count) - 1:
            unseen.append(t)
            left -= count[t]
        if left <= 0:
            break
    held = np.zeros(len(names), dtype=bool)
    held[[code_of[t] for t in unseen]] = True
    by_id = pc.sort_indices(ids).to_numpy() if n else np.zeros(0, np.int64)  # stable: equal ids keep their order
    candidates = by_id[(~held[codes] & (sizes[codes] >= 2))[by_id]]  # positions, in clip-id order
    topo_of = codes
    sorted_ids = ids.take(by_id)
    if n > 1 and pc.any(pc.equal(sorted_ids.slice(1), sorted_ids.slice(0, n - 1))).as_py():
        # a repeated id takes the topology of its last row, as a dict from id to topology would
        id_codes = pc.dictionary_encode(ids).indices.to_numpy()
        last = np.zeros(int(id_codes.max()) + 1, dtype=np.int64)
        np.maximum.at(last, id_codes, np.arange(n))
        topo_of = codes[last[id_codes]]
    del sorted_ids
    train_left = np.where(held, 0, sizes)
    seen: list[str] = []
    for k in rng.permutation(len(candidates)):
        if len(seen) >= n_seen:
            break
        pos = candidates[k]
        t = topo_of[pos]
        if train_left[t] > 1:
            seen.append(ids[int(pos)].as_py())
            train_left[t] -= 1
    return {
        "val_unseen_topologies": sorted(unseen),
        "val_seen": sorted(seen),
        "seed": seed,
        "clips": n,
        "val_unseen_clips": sum(count[t] for t in unseen),
    }


@dataclass
class Split(DatasetStage):
    """Assign ``train`` / ``val_seen`` / ``val_unseen`` (column ``split``).

    Attributes:
        val_fraction: share of clips in validation (both kinds together).
        seed: the split is a function of the clip ids, their topologies and this seed.
        min_per_split: at least this many clips per validation kind where the data allows.
    """

    name = "split"
    plan_columns = ("clip_id", "topology_hash")
    changes_columns = ("split",)
    val_fraction: float = 0.05
    seed: int = 0
    min_per_split: int = 1

    def plan(self, view: DatasetView) -> dict:
        if len(view) == 0:
            return plan_split([], [], self.val_fraction, self.seed, self.min_per_split)
        with system_memory_pool():  # what the reads free is reused, not kept in proportion to the table
            plan = plan_split(
                view.reader.read_column("clip_id"),
                view.reader.read_column("topology_hash"),
                self.val_fraction,
                self.seed,
                self.min_per_split,
            )
        empty = [
            name
            for name, n in ((VAL_UNSEEN, plan["val_unseen_clips"]), (VAL_SEEN, len(plan["val_seen"])))
            if n < self.min_per_split
        ]
        if empty:
            # said, not silent: a run whose data cannot fill a validation split shows it in the log and the report
            msg = (
                f"{', '.join(empty)} got fewer than min_per_split={self.min_per_split} clip(s) of "
                f"{plan['clips']} ({plan['clips'] - plan['val_unseen_clips']} outside held-out topologies; "
                f"val_seen needs a topology with at least two clips, val_unseen a topology besides the "
                f"training ones)"
            )
            log.warning("split: %s", msg)
            plan["warnings"] = [msg]
        return plan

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

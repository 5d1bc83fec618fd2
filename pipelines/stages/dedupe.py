"""Deduplication: clips with the same rig and the same motion (within a tolerance) are kept once.

Candidates share ``rig_hash`` (topology plus quantised rest geometry) and frame count; among them, two
clips are duplicates when every joint's world position, taken relative to the first-frame root and
divided by the rest skeleton's extent, differs by at most ``tolerance`` in every frame. The first clip in
dataset order is kept. The plan reads the rig hash and frame count columns of the whole input once and finds
the candidate groups by one stable sort of them (Arrow and numpy arrays: some tens of bytes a clip, no Python
object per clip), then loads only the clips of candidate groups, one at a time, through a reader that does not
memory-map the shards and keeps two open, so memory does not grow with the table. The groups are independent:
they are compared in pieces of about :data:`PIECE_CLIPS` clips on the run's workers
(:meth:`~mobjaverse_pipelines.base.DatasetView.map`), whose compiled FK is loaded already; within a
group a clip is compared only with kept clips whose signature means are near its own, and only a bounded
number of signatures is held, so memory does not grow with a group (a group of thousands of clips of one rig
is common in generated or mocap data).

Reason code: ``duplicate`` (drop; the message names the clip kept).
"""

from __future__ import annotations

import itertools
from collections import OrderedDict, defaultdict
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from mobjaverse.data import Clip
from mobjaverse.shards import system_memory_pool

from ..base import ClipSource, DatasetStage, DatasetView, Drop

#: signatures a group's comparison keeps at once (the rest are computed again when a candidate needs them)
SIGNATURE_CACHE = 256
#: clips of the candidate groups in one piece of the plan's work on the run's workers
PIECE_CLIPS = 64


def candidate_groups(rigs: pa.ChunkedArray | pa.Array, frames: pa.ChunkedArray | pa.Array) -> list[np.ndarray]:
    """The positions of the clips sharing a rig hash and a frame count, for every such set of two or more.

    Groups come in the order of their first clip, positions in dataset order (as a dict of lists filled in one
    pass would give them). One stable sort of the two columns and a comparison of neighbours find them, on
    Arrow and numpy arrays (some tens of bytes a clip; a hash table of the rig hashes would cost ~200).
    """
    table = pa.table({"rig": rigs, "frames": frames})
    order = pc.sort_indices(table, sort_keys=[("rig", "ascending"), ("frames", "ascending")]).to_numpy()
    n = len(order)
    if n < 2:
        return []
    new = np.zeros(n, dtype=bool)
    new[0] = True
    for name in ("rig", "frames"):
        col = table.column(name).take(order)
        same = pc.fill_null(pc.equal(col.slice(1), col.slice(0, n - 1)), False).to_numpy(zero_copy_only=False)
        both_null = pc.is_null(col.slice(1)).to_numpy(zero_copy_only=False) & pc.is_null(col.slice(0, n - 1)).to_numpy(
            zero_copy_only=False
        )
        new[1:] |= ~(same | both_null)
        del col
    starts = np.flatnonzero(new)
    sizes = np.diff(np.append(starts, n))
    multi = sizes > 1
    # the sort is stable, so a group's sorted run lists its positions in dataset order, the first one first
    groups = [order[a : a + k] for a, k in zip(starts[multi], sizes[multi], strict=True)]
    groups.sort(key=lambda g: int(g[0]))
    return groups


def _piece_duplicates(work: tuple[Dedupe, ClipSource, list[list[int]]]) -> list[tuple[int, int]]:
    """``(duplicate, kept)`` positions within some candidate groups (a piece of :meth:`Dedupe.plan`, in a worker
    or in the driver). Clips by position come from the view's :class:`~mobjaverse_pipelines.base.ClipSource`,
    which does not map the shards (a plan reads clips from all over the table, and mapped pages it touched
    would stay resident) and keeps two open."""
    stage, clips, groups = work
    return [pair for g in groups for pair in stage._group_duplicates(clips, g).items()]


def motion_signature(clip: Clip) -> np.ndarray:
    """``(T, J, 3)`` world positions relative to the first-frame root, in units of the rest extent."""
    _, p = clip.world()
    return (p - p[:1, :1]) / clip.skeleton.extent()


@dataclass
class Dedupe(DatasetStage):
    """Drop clips whose rig and motion repeat an earlier clip's.

    Attributes:
        tolerance: largest joint position difference, as a fraction of the rest extent, between duplicates.
    """

    name = "dedupe"
    changes_columns = ()  # it only drops clips, all named by its plan
    plan_columns = ("rig_hash", "num_frames", "clip_id")  # and the clips of candidate groups, through view.clips()
    #: what :func:`motion_signature` looks at: the skeleton and the motion
    plan_clip_columns = ("parents", "rest_positions", "rest_rotations", "rotations", "offsets", "fps", "num_frames")
    tolerance: float = 1e-3

    def plan(self, view: DatasetView) -> dict:
        if len(view) == 0:
            return {"duplicates": {}, "candidate_groups": 0}
        with system_memory_pool():  # what the reads free is reused, not kept in proportion to the table
            groups = candidate_groups(view.reader.read_column("rig_hash"), view.reader.read_column("num_frames"))
            # the groups are independent: pieces of about PIECE_CLIPS clips go to the run's workers
            pieces, piece, size = [], [], 0
            for g in groups:
                piece.append(g.tolist())
                size += len(g)
                if size >= PIECE_CLIPS:
                    pieces.append(piece)
                    piece, size = [], 0
            pieces += [piece] if piece else []
            clips = view.clips()
            work = [(self, clips, p) for p in pieces]
            found = [pair for part in view.map(_piece_duplicates, work) for pair in part]
            ids = view.reader.read_column("clip_id")  # read only now: the ids of the duplicates and the clips kept
            dup, kept = (ids.take(np.array([p[k] for p in found], dtype=np.int64)).to_pylist() for k in (0, 1))
        return {"duplicates": dict(zip(dup, kept, strict=True)), "candidate_groups": len(groups)}

    def _group_duplicates(self, view: DatasetView, members: list[str]) -> dict[str, str]:
        """Each member that repeats an earlier kept member (the first such in order), as ``{clip: kept}``.

        Two signatures within ``tolerance`` everywhere have the means of any part of them within ``tolerance``
        too, so a kept clip is filed under the means of its signature's three thirds, in cells of twice the
        tolerance, and a new clip is compared only with the kept clips of its own and the 26 neighbouring
        cells, in the order they were kept: the answer is the all-pairs one. What is held per kept clip is its
        id and cell; the signatures of recent clips are cached (:data:`SIGNATURE_CACHE` of them) and others are
        computed again when a candidate needs them, so memory does not grow with a group.
        """
        width = max(2.0 * self.tolerance, 1e-12)
        cells: dict[tuple[int, ...], list[tuple[int, str]]] = defaultdict(list)
        cache: OrderedDict[str, np.ndarray] = OrderedDict()

        def signature(cid: str) -> np.ndarray:
            sig = cache.pop(cid, None)
            if sig is None:
                sig = motion_signature(view.clip(cid))
            cache[cid] = sig
            if len(cache) > SIGNATURE_CACHE:
                cache.popitem(last=False)
            return sig

        found: dict[str, str] = {}
        for order, cid in enumerate(members):
            sig = signature(cid)
            cell = tuple(int(np.floor(float(part.mean()) / width)) for part in np.array_split(sig.ravel(), 3))
            candidates = sorted(
                c for near in itertools.product(*[(i - 1, i, i + 1) for i in cell]) for c in cells.get(near, ())
            )
            match = next((k for _, k in candidates if np.abs(sig - signature(k)).max() <= self.tolerance), None)
            if match is None:
                cells[cell].append((order, cid))
            else:
                found[cid] = match
        return found

    def planned_drops(self, plan):
        return list(plan["duplicates"])

    def prepare(self, plan):
        self._dup = plan["duplicates"]

    def apply(self, clip: Clip):
        kept = self._dup.get(clip.clip_id)
        if kept is not None:
            raise Drop("duplicate", f"same rig and motion as {kept}")
        return clip

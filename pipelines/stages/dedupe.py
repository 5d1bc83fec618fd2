"""Deduplication: clips with the same rig and the same motion (within a tolerance) are kept once.

Candidates share ``rig_hash`` (topology plus quantised rest geometry) and frame count; among them, two
clips are duplicates when every joint's world position, taken relative to the first-frame root and
divided by the rest skeleton's extent, differs by at most ``tolerance`` in every frame. The first clip in
dataset order is kept. The plan reads the light columns of the whole input once and loads only the clips
of candidate groups, one at a time, so memory stays bounded by the largest group.

Reason code: ``duplicate`` (drop; the message names the clip kept).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from mobjaverse.data import Clip

from ..base import DatasetStage, DatasetView, Drop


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
    tolerance: float = 1e-3

    def plan(self, view: DatasetView) -> dict:
        ids, rigs, frames = view.column("clip_id"), view.column("rig_hash"), view.column("num_frames")
        groups: dict[tuple, list[str]] = defaultdict(list)
        for cid, rig, t in zip(ids, rigs, frames, strict=True):
            groups[(rig, t)].append(cid)
        duplicates: dict[str, str] = {}
        for members in groups.values():
            if len(members) < 2:
                continue
            kept: list[tuple[str, np.ndarray]] = []
            for cid in members:
                sig = motion_signature(view.clip(cid))
                match = next((k for k, s in kept if np.abs(sig - s).max() <= self.tolerance), None)
                if match is None:
                    kept.append((cid, sig))
                else:
                    duplicates[cid] = match
        return {"duplicates": duplicates, "candidate_groups": sum(len(m) > 1 for m in groups.values())}

    def prepare(self, plan):
        self._dup = plan["duplicates"]

    def apply(self, clip: Clip):
        kept = self._dup.get(clip.clip_id)
        if kept is not None:
            raise Drop("duplicate", f"same rig and motion as {kept}")
        return clip

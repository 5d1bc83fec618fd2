"""Categories: the eight Mobjaverse labels, carried from metadata where known, else inferred and marked so.

A category in the clip's metadata (the ``category`` column: the public release's datalist, or a reader
that knows it) is kept with ``category_inferred = False``. Otherwise a simple heuristic reads the rest
skeleton (Y up, after standardisation), and the clip gets ``category_inferred = True``:

1. **Feet**: leaves within ``ground_tol`` times the skeleton's extent of its lowest joint. Feet closer
   than ``foot_span`` bones along the tree are one foot (heel and toe of one leg); ``legs`` is the number
   of such groups.
2. No joint with two or more children (a single chain): ``serpentine`` from ``min_chain`` joints on,
   else ``others`` (a short chain is a hinged prop, not a snake).
3. ``legs`` >= 8: ``octopod``; 6 or 7: ``hexapod``; 4 or 5 (a tail may touch the ground): ``quadruped``.
4. 2 or 3 legs: ``avian`` when the skeleton is much wider than tall (horizontal span above
   ``wing_ratio`` times its height: spread wings), else ``biped``.
5. No legs and a flat body (height below ``flat_ratio`` times the horizontal span): ``aquatic``.
6. Anything else: ``others``.

Order (issue 14): metadata first, then the category the vlm_filter stage's judge named (a VLM answering
the prompt's body-plan question; the offline judge names none), then the heuristic. ``category_source``
records which: ``metadata``, ``vlm`` or ``heuristic``.

The decision row's metrics carry the features (``legs``, ``leaves``, ``branch_joints``, ``symmetry``: the
fraction of legs with a partner leg of the same joint count), so the rule can be audited and retuned.
Reason codes: ``category_inferred``, ``category_vlm``, ``category_unknown_label`` (a label outside the eight,
replaced).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse.data import Clip, Skeleton
from mobjaverse.synthetic import CATEGORIES
from mobjaverse.topology import children_lists, joint_depths

from ..base import Transform


def tree_distance(parents: np.ndarray, depth: np.ndarray, a: int, b: int) -> int:
    """Edges on the tree path between joints ``a`` and ``b``."""
    da, db = int(depth[a]), int(depth[b])
    n = 0
    while a != b:
        if da >= db:
            a, da = int(parents[a]), da - 1
        else:
            b, db = int(parents[b]), db - 1
        n += 1
    return n


def skeleton_features(skel: Skeleton, ground_tol: float = 0.15, foot_span: int = 3) -> dict[str, float]:
    """Features the category heuristic reads (see the module docstring)."""
    parents = skel.parents
    pos = skel.rest_positions.astype(np.float64)
    kids = children_lists(parents)
    depth = joint_depths(parents)
    extent = skel.extent()
    leaves = [j for j in range(1, len(parents)) if not kids[j]]
    low = pos[:, 1].min()
    feet = [j for j in leaves if pos[j, 1] <= low + ground_tol * extent]
    group = list(range(len(feet)))  # union-find over feet

    def find(i):
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    for a in range(len(feet)):
        for b in range(a + 1, len(feet)):
            if tree_distance(parents, depth, feet[a], feet[b]) <= foot_span:
                group[find(a)] = find(b)
    roots = sorted({find(i) for i in range(len(feet))})
    # leg length: depth of the foot below the nearest branching joint
    lengths = []
    for r in roots:
        j, n = feet[r], 0
        while parents[j] >= 0 and len(kids[parents[j]]) < 2:
            j, n = int(parents[j]), n + 1
        lengths.append(n + 1)
    paired = sum(1 for i, n in enumerate(lengths) if any(m == n for k, m in enumerate(lengths) if k != i))
    span = float(max(np.ptp(pos[:, 0]), np.ptp(pos[:, 2])))
    return {
        "joints": float(len(parents)),
        "legs": float(len(roots)),
        "leaves": float(len(leaves)),
        "branch_joints": float(sum(1 for k in kids if len(k) >= 2)),
        "symmetry": paired / len(roots) if roots else 0.0,
        "height": float(np.ptp(pos[:, 1])),
        "span": span,
    }


def infer_category(f: dict[str, float], wing_ratio: float = 1.5, flat_ratio: float = 0.35, min_chain: int = 5) -> str:
    """The category the features suggest (the rule in the module docstring)."""
    legs = int(f["legs"])
    if f["branch_joints"] == 0:
        return "serpentine" if f["joints"] >= min_chain else "others"
    if legs >= 8:
        return "octopod"
    if legs >= 6:
        return "hexapod"
    if legs >= 4:
        return "quadruped"
    if legs >= 2:
        return "avian" if f["span"] > wing_ratio * f["height"] else "biped"
    if legs == 0 and f["height"] < flat_ratio * f["span"]:
        return "aquatic"
    return "others"


@dataclass
class Categories(Transform):
    """Carry known categories; infer the others from the skeleton and mark them inferred.

    Attributes:
        ground_tol: a leaf this close to the lowest joint (fraction of the extent) is a foot.
        foot_span: feet at most this many bones apart along the tree are one foot.
        wing_ratio: two-legged and wider than this times the height: avian.
        flat_ratio: legless and flatter than this times the span: aquatic.
        min_chain: a single chain of at least this many joints: serpentine.
        use_vlm: take the category the vlm_filter judge named (``meta["vlm"]["category"]``) before the heuristic.
    """

    name = "categories"
    ground_tol: float = 0.15
    foot_span: int = 3
    wing_ratio: float = 1.5
    flat_ratio: float = 0.35
    min_chain: int = 5
    use_vlm: bool = True

    def transform(self, clip: Clip):
        label = clip.meta.get("category")
        if label in CATEGORIES:
            update = {}
            if clip.meta.get("category_inferred") is None:
                update["category_inferred"] = False
            if clip.meta.get("category_source") is None:
                update["category_source"] = "heuristic" if clip.meta.get("category_inferred") else "metadata"
            return (clip.replace(meta_update=update), None) if update else clip
        vlm = clip.meta.get("vlm") or {}
        if self.use_vlm and vlm.get("category") in CATEGORIES:  # the VLM judge named the body plan it saw
            out = clip.replace(meta_update={"category": vlm["category"], "category_inferred": True,
                                            "category_source": "vlm"})  # fmt: skip
            conf = {"confidence": float(vlm["confidence"])} if vlm.get("confidence") is not None else {}
            return out, "category_vlm", f"{vlm['category']}: named by {vlm.get('judge')} ({vlm.get('model')})", conf
        f = skeleton_features(clip.skeleton, self.ground_tol, self.foot_span)
        cat = infer_category(f, self.wing_ratio, self.flat_ratio, self.min_chain)
        out = clip.replace(meta_update={"category": cat, "category_inferred": True, "category_source": "heuristic"})
        detail = f"{cat}: {int(f['legs'])} legs, {int(f['branch_joints'])} branching joints"
        if label is None:
            return out, "category_inferred", detail, f
        return out, "category_unknown_label", f"label {label!r} is not one of the eight; inferred {detail}", f

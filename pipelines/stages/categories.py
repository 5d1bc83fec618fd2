"""Categories: the eight Mobjaverse labels, carried from metadata where known, else inferred and marked so.

A category in the clip's metadata (the ``category`` column: the public release's datalist, or a reader
that knows it) is kept with ``category_inferred = False``. Otherwise a documented heuristic reads the body
plan of the standardised clip (Y up, ground at y = 0) over the **whole clip**, not one frame, and the clip
gets ``category_inferred = True``. Joint names are never read. Measured on a hand-labelled set of real and
generated rigs (:mod:`mobjaverse_pipelines.category_eval`, docs/categories.md).

1. **Feet**: joints within ``ground_tol`` times the body height of the ground in at least ``min_contact``
   of the frames (a walking foot is lifted half the time; a static clip counts its one pose).
2. **Legs**: feet joined by a tree path that stays below ``foot_height`` times the body height are one
   foot (heel, toes and claws of one leg); a foot is a leg when the body above it rises at least
   ``leg_rise`` times the clip's extent (fins and props lying on the ground are not legs).
3. No joint with two or more children (a single chain): ``serpentine`` from ``min_chain`` joints on when
   the chain lies flat (vertical extent below half the horizontal one), else ``others``.
4. ``legs`` >= 8: ``octopod``; 6 or 7: ``hexapod``; 4 or 5 (a tail may touch the ground): ``quadruped``.
5. 2 or 3 legs: the **arms** are the largest pair of sibling subtrees that hold no foot, with the same
   joint count and reaches within 20%. ``avian`` when the arms reach more than ``wing_ratio`` times the
   legs (wings), or when the body from the pelvis (where the legs meet) to the arms' root is not upright
   (its rise is below ``upright`` of its length: a bird's horizontal back); else ``biped``, whatever the
   joint count (fingers, toes, armour plates and helper bones change no part of this).
6. Fewer than 2 legs and a flat body (vertical extent below ``flat_ratio`` times the horizontal span):
   ``aquatic``.
7. Anything else: ``others``.

Order (issue 14): metadata first, then the category the vlm_filter stage's judge named (a VLM answering
the prompt's body-plan question; the offline judge names none), then the heuristic. ``category_source``
records which: ``metadata``, ``vlm`` or ``heuristic``.

The decision row's metrics carry the features (``legs``, ``feet``, ``branch_joints``, ``arm_ratio``,
``upright``, ``height``, ``span``), so every label can be audited and the rule retuned.
Reason codes: ``category_inferred``, ``category_vlm``, ``category_unknown_label`` (a label outside the eight,
replaced).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobjaverse import kinematics
from mobjaverse.data import Clip
from mobjaverse.topology import children_lists, joint_depths
from mobjaverse_schemas import CATEGORIES

from ..base import Transform

#: frames of a clip the features look at (evenly spaced)
MAX_FRAMES = 64
MAX_FEET = 256


def _path(parents: np.ndarray, depth: np.ndarray, a: int, b: int) -> tuple[list[int], int]:
    """The joints on the tree path between ``a`` and ``b`` (both included), and their lowest common ancestor."""
    left, right = [a], [b]
    while a != b:
        if depth[a] >= depth[b]:
            a = int(parents[a])
            left.append(a)
        else:
            b = int(parents[b])
            right.append(b)
    return left + right[-2::-1], a


def _subtree_sizes_and_reach(parents: np.ndarray, bone: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joints in each joint's subtree, and the longest bone-length path from each joint down to a leaf."""
    j = len(parents)
    size, reach = np.ones(j, dtype=np.int64), np.zeros(j)
    for i in range(j - 1, 0, -1):  # children come after parents
        p = parents[i]
        size[p] += size[i]
        reach[p] = max(reach[p], reach[i] + bone[i])
    return size, reach


def _path_length(bone: np.ndarray, parents: np.ndarray, joint: int, ancestor: int) -> float:
    """Bone length from ``joint`` up to its ``ancestor``."""
    n = 0.0
    while joint != ancestor and joint >= 0:
        n += bone[joint]
        joint = int(parents[joint])
    return n


def _sibling_pairs(parents, kids, size, reach, bone, med, excluded):
    """Mirror-candidate limb pairs ``(reach, a, b)``: sibling subtrees of one size, reaches within 20%, side by
    side at one height (in the typical pose), neither in ``excluded``."""
    for cs in kids:
        cand = [c for c in cs if not excluded[c]]
        for ai, a in enumerate(cand):
            for b in cand[ai + 1 :]:
                ra, rb = reach[a] + bone[a], reach[b] + bone[b]
                if size[a] != size[b] or min(ra, rb) < 0.8 * max(ra, rb) or max(ra, rb) <= 0:
                    continue
                apart = float(np.linalg.norm((med[a] - med[b])[[0, 2]]))
                if apart > 0 and abs(med[a, 1] - med[b, 1]) <= 0.25 * apart:
                    yield max(ra, rb), a, b


def _two_arms_two_legs(parents, kids, size, reach, bone, med, hmed, tall, wing_ratio) -> bool:
    """The classic humanoid pattern without foot joints: a low limb pair, a higher pair of similar reach above it."""
    pairs = list(_sibling_pairs(parents, kids, size, reach, bone, med, np.zeros(len(parents), dtype=bool)))
    for rl, la, lb in pairs:
        if min(hmed[la], hmed[lb]) > 0.3 * tall:
            continue  # a leg pair starts near the ground
        for ru, ua, ub in pairs:
            d = (med[ua] + med[ub]) / 2 - (med[la] + med[lb]) / 2
            n = float(np.linalg.norm(d))
            if ua in (la, lb) or n <= 0 or d[1] < 0.7 * n or d[1] < 0.2 * tall:
                continue  # the arm pair sits clearly above the legs, on an upright body
            if ru <= wing_ratio * rl:
                return True
    return False


def skeleton_features(
    clip: Clip,
    ground_tol: float = 0.15,
    min_contact: float = 0.1,
    foot_height: float = 0.2,
    leg_rise: float = 0.12,
    wing_ratio: float = 1.6,
) -> dict[str, float]:
    """The body-plan features the heuristic reads (see the module docstring), from the posed clip."""
    s = clip.skeleton
    parents = s.parents.astype(np.int64)
    j = len(parents)
    m = clip.motion
    frames = np.unique(np.linspace(0, m.num_frames - 1, min(MAX_FRAMES, m.num_frames)).astype(np.int64))
    pos = kinematics.forward(parents, s.rest_rotations, s.rest_positions, m.rotations[frames], m.offsets[frames])[1]
    y = pos[..., 1]
    ground = float(y.min())
    height = float(np.median(np.ptp(y, axis=1)))
    span = float(np.median(np.maximum(np.ptp(pos[..., 0], axis=1), np.ptp(pos[..., 2], axis=1))))
    extent = max(float(np.median(np.ptp(pos, axis=1).max(axis=-1))), 1e-9)  # of one pose, not of the whole path
    tall = max(height, 0.05 * extent)
    med = np.median(pos, axis=0)  # (J, 3): a typical pose
    hmed = med[:, 1] - ground
    kids = children_lists(parents)
    depth = joint_depths(parents)
    bone = np.zeros(j)
    bone[1:] = np.linalg.norm(med[1:] - med[parents[1:]], axis=-1)
    size, reach = _subtree_sizes_and_reach(parents, bone)

    contact = ((y - ground) <= ground_tol * tall).mean(axis=0)  # (J,)
    feet = [int(i) for i in np.argsort(hmed)[:MAX_FEET] if contact[i] >= min_contact]
    group = {f: f for f in feet}

    def find(i):
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    low = foot_height * tall
    for ai, a in enumerate(feet):
        for b in feet[ai + 1 :]:
            if find(a) != find(b):
                path, _ = _path(parents, depth, a, b)
                if hmed[path].max() <= low:
                    group[find(a)] = find(b)
    members: dict[int, list[int]] = {}
    for f in feet:
        members.setdefault(find(f), []).append(f)
    legs = []  # (lca of the foot, foot height)
    for fs in members.values():
        top = fs[0]
        for f in fs[1:]:
            top = _path(parents, depth, top, f)[1]
        a, rise, foot_y = top, 0.0, float(hmed[fs].min())
        while a >= 0:
            rise = max(rise, float(hmed[a]) - foot_y)
            a = int(parents[a])
        if rise >= leg_rise * extent:
            legs.append((top, fs))

    feats = {
        "joints": float(j),
        "feet": float(len(feet)),
        "legs": float(len(legs)),
        "leaves": float(sum(1 for k in kids if not k)),
        "branch_joints": float(sum(1 for k in kids if len(k) >= 2)),
        "height": height,
        "span": span,
        "arm_ratio": 0.0,
        "upright": 1.0,
    }
    if 2 <= len(legs) <= 3:
        pelvis = legs[0][0]
        for top, _ in legs[1:]:
            pelvis = _path(parents, depth, pelvis, top)[1]
        footed = np.zeros(j, dtype=bool)
        for _, fs in legs:
            for f in fs:
                a = f
                while a >= 0 and not footed[a]:
                    footed[a] = True
                    a = int(parents[a])
        best = None
        for ra, a, _ in _sibling_pairs(parents, kids, size, reach, bone, med, footed):
            if best is None or ra > best[0]:
                best = (ra, int(parents[a]))
        if best is not None:
            feats["arm_ratio"] = float(
                best[0] / max(np.mean([_path_length(bone, parents, fs[0], pelvis) for _, fs in legs]), 1e-9)
            )
            d = med[best[1]] - med[pelvis]
            n = float(np.linalg.norm(d))
            feats["upright"] = float(d[1] / n) if n > 1e-9 else 1.0
    elif len(legs) < 2:
        feats["humanoid"] = float(_two_arms_two_legs(parents, kids, size, reach, bone, med, hmed, tall, wing_ratio))
    feats["depth"] = float(depth.max())
    return feats


def infer_category(
    f: dict[str, float], wing_ratio: float = 1.6, upright: float = 0.5, flat_ratio: float = 0.35, min_chain: int = 5
) -> str:
    """The category the features suggest (the rule in the module docstring)."""
    legs = int(f["legs"])
    if f["branch_joints"] == 0:
        flat = f["height"] < 0.5 * f["span"]
        return "serpentine" if f["joints"] >= min_chain and flat else "others"
    if legs >= 8:
        return "octopod"
    if legs >= 6:
        return "hexapod"
    if legs >= 4:
        return "quadruped"
    if legs >= 2:
        return "avian" if f["arm_ratio"] > wing_ratio or f["upright"] < upright else "biped"
    if f.get("humanoid"):
        return "biped"
    if f["depth"] < 3:
        return "others"  # a fan of rigid parts, not a body
    if f["height"] < flat_ratio * f["span"]:
        return "aquatic"
    return "others"


@dataclass
class Categories(Transform):
    """Carry known categories; infer the others from the body plan and mark them inferred.

    Attributes:
        ground_tol: a joint this close to the ground (fraction of the body height) touches it.
        min_contact: a joint touching the ground in at least this fraction of the frames is a foot.
        foot_height: feet joined by a tree path below this fraction of the body height are one foot.
        leg_rise: a foot is a leg when the body above it rises at least this fraction of the extent.
        wing_ratio: two-legged with arms reaching more than this times the legs: avian.
        upright: two-legged with a body from pelvis to arms rising less than this (sine): avian.
        flat_ratio: legless and flatter than this times the span: aquatic.
        min_chain: a single flat chain of at least this many joints: serpentine.
        use_vlm: take the category the vlm_filter judge named (``meta["vlm"]["category"]``) before the heuristic.
    """

    name = "categories"
    ground_tol: float = 0.15
    min_contact: float = 0.1
    foot_height: float = 0.2
    leg_rise: float = 0.12
    wing_ratio: float = 1.6
    upright: float = 0.5
    flat_ratio: float = 0.35
    min_chain: int = 5
    use_vlm: bool = True

    def infer(self, clip: Clip) -> tuple[str, dict[str, float]]:
        """The inferred category of ``clip`` and the features behind it."""
        f = skeleton_features(
            clip, self.ground_tol, self.min_contact, self.foot_height, self.leg_rise, self.wing_ratio
        )
        return infer_category(f, self.wing_ratio, self.upright, self.flat_ratio, self.min_chain), f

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
            out = clip.replace(
                meta_update={"category": vlm["category"], "category_inferred": True, "category_source": "vlm"}
            )
            conf = {"confidence": float(vlm["confidence"])} if vlm.get("confidence") is not None else {}
            return out, "category_vlm", f"{vlm['category']}: named by {vlm.get('judge')} ({vlm.get('model')})", conf
        cat, f = self.infer(clip)
        out = clip.replace(meta_update={"category": cat, "category_inferred": True, "category_source": "heuristic"})
        detail = f"{cat}: {int(f['legs'])} legs, {int(f['branch_joints'])} branching joints"
        if label is None:
            return out, "category_inferred", detail, f
        return out, "category_unknown_label", f"label {label!r} is not one of the eight; inferred {detail}", f

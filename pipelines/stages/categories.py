"""Categories: the eight Mobjaverse labels, one per rig, carried from metadata where known, else inferred.

A category belongs to a character, not to one of its clips: the stage is a dataset stage whose plan decides
each **rig** (an asset, or an asset and its skeleton where one asset holds several: :func:`rig_groups`) once,
from the evidence of all its clips and its rest pose, and whose ``apply`` gives every clip of the rig that
label. In order:

1. a category given in the clips' metadata (the ``category`` column: the public release's datalist, or a reader
   that knows it): the most common such label over the rig's clips, ``category_inferred = False``;
2. the category the vlm_filter stage's judge named (a VLM answering the prompt's body-plan question; the offline
   judge names none), combined over the rig's clips by votes weighted by confidence;
3. the heuristic: each clip's own label from the poses in which it **stands** (the sampled frames at least
   ``stand_frames`` of the clip's tall poses: a clip that ends lying down is judged on its first part), and the
   rest pose's label; the clips that stand (their standing height at least ``stand_clips`` of the rig's: not
   one spent lying, sitting or crawling) and the rest pose vote, ties going to the rest pose, else to the
   tallest standing clip.

``category_source`` records which: ``metadata``, ``vlm`` or ``heuristic``. Joint names are never read. Measured
on labelled, tuning and held-out rigs (:mod:`mobjaverse_pipelines.category_eval`, docs/categories.md).

The body-plan rule on a set of poses (Y up, ground at the lowest joint):

1. **Feet**: joints within ``ground_tol`` times the body height of the ground in at least ``min_contact``
   of the poses (a walking foot is lifted half the time; the rest pose counts its one pose).
2. **Legs**: feet are one foot when one is the other's ancestor (ankle and toe), when a tree path below
   ``foot_height`` times the body height joins them through a low joint (heel, toes and claws of one leg), or
   when they stand within ``foot_merge`` of the height of each other (an IK target on its foot); a foot is a
   leg when the body above it rises at least ``leg_rise`` times the pose's extent (fins and props lying on the
   ground are not legs).
3. No joint with two or more children (a single chain): ``serpentine`` from ``min_chain`` joints on when
   the chain lies flat (vertical extent below half the horizontal one), else ``others``.
4. ``legs`` >= 8: ``octopod``; 6 or 7: ``hexapod``; 4 or 5 (a tail may touch the ground): ``quadruped``.
5. 2 or 3 legs: the **arms** are the largest pair of sibling subtrees that hold no foot, of one joint count
   within a few (a finger more on one hand, a prop in it), reaches within 20%, and reaching at least
   :data:`MIN_ARM` of the legs (smaller pairs are fingers or plates). ``avian`` when the arms reach more than
   ``wing_ratio`` times the legs (wings), or when the body from the pelvis (where the legs meet) to the arms'
   root is not upright (its rise is below ``upright`` of its length: a bird's horizontal back); else
   ``biped``, whatever the joint count (fingers, toes, armour plates and helper bones change no part of this).
6. Fewer than 2 legs and a flat body (vertical extent below ``flat_ratio`` times the horizontal span):
   ``aquatic``.
7. Anything else: ``others``.

The plan (``_plan.json``) holds per rig its label, source, rule, the clip that decided, the votes and the
number of voting clips, and per clip ``[rig, its own label, *CLIP_FEATURES]``: tens of bytes a clip; the plan
reads clips one at a time in pieces of :data:`PIECE_CLIPS` on the run's workers and keeps only those summaries.
Each clip's decision row carries its own features (``clip_*``) and its rig's votes (``rig_votes_*``,
``rig_clips``, ``rig_voters``), so every label can be audited and the rule retuned.
Reason codes: ``category_inferred``, ``category_vlm``, ``category_rig`` (a clip given the label its rig's
metadata names), ``category_unknown_label`` (a label outside the eight, replaced).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from mobjaverse import kinematics
from mobjaverse.data import Clip
from mobjaverse.shards import system_memory_pool
from mobjaverse.topology import children_lists, joint_depths
from mobjaverse_schemas import CATEGORIES

from ..base import DatasetStage, DatasetView

log = logging.getLogger(__name__)

#: frames of a clip the features look at (evenly spaced)
MAX_FRAMES = 64
MAX_FEET = 256
#: clips of one piece of the plan's work on the run's workers
PIECE_CLIPS = 64
#: a pair of limbs reaching less than this times the legs is no pair of arms (fingers, toes, plates)
MIN_ARM = 0.25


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
                # of one joint count within a few (a finger more on one hand, a prop in it), reaches within 20%
                if abs(size[a] - size[b]) > max(2, 0.25 * max(size[a], size[b])):
                    continue
                if min(ra, rb) < 0.8 * max(ra, rb) or max(ra, rb) <= 0:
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


def skeleton_features(clip: Clip, **thresholds: float) -> dict[str, float]:
    """The body-plan features the heuristic reads (see the module docstring), from all sampled poses of the clip;
    ``thresholds``: those of :func:`pose_features`."""
    return pose_features(clip.skeleton.parents, sampled_positions(clip), **thresholds)


def sampled_positions(clip: Clip) -> np.ndarray:
    """``(F, J, 3)`` world joint positions of up to :data:`MAX_FRAMES` evenly spaced frames."""
    s, m = clip.skeleton, clip.motion
    frames = np.unique(np.linspace(0, m.num_frames - 1, min(MAX_FRAMES, m.num_frames)).astype(np.int64))
    return kinematics.forward(
        s.parents.astype(np.int64), s.rest_rotations, s.rest_positions, m.rotations[frames], m.offsets[frames]
    )[1]


def pose_features(
    parents: np.ndarray,
    pos: np.ndarray,
    ground_tol: float = 0.15,
    min_contact: float = 0.1,
    foot_height: float = 0.2,
    leg_rise: float = 0.12,
    wing_ratio: float = 1.6,
    foot_merge: float = 0.02,
) -> dict[str, float]:
    """The body-plan features of the poses ``pos`` ``(F, J, 3)`` (Y up) of a skeleton with ``parents``."""
    parents = np.asarray(parents, dtype=np.int64)
    j = len(parents)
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
    feet = [int(i) for i in np.argsort(hmed, kind="stable")[:MAX_FEET] if contact[i] >= min_contact]
    group = {f: f for f in feet}

    def find(i):
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    low = foot_height * tall
    near = foot_merge * tall
    for ai, a in enumerate(feet):
        for b in feet[ai + 1 :]:
            if find(a) != find(b):
                path, lca = _path(parents, depth, a, b)
                if float(np.linalg.norm(med[a] - med[b])) <= near:
                    group[find(a)] = find(b)  # a target standing where the foot stands (IK)
                elif lca in (a, b) or (hmed[path].max() <= low and hmed[lca] <= 0.5 * low):
                    group[find(a)] = find(b)  # one foot: ankle and toe, or heel, toes and claws joined low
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
        leg_len = max(float(np.mean([_path_length(bone, parents, fs[0], pelvis) for _, fs in legs])), 1e-9)
        if best is not None and best[0] < MIN_ARM * leg_len:
            best = None  # fingers, toes or plates, not arms
        if best is not None:
            feats["arm_ratio"] = float(best[0] / leg_len)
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


def rig_groups(asset_ids, skeletons) -> tuple[list[str], np.ndarray]:
    """The rig of every clip: its asset, or its asset and skeleton where one asset holds several skeletons.

    The skeleton is told apart by its ``topology_hash``: the ``rig_hash`` (topology and quantised rest geometry)
    of standardised clips depends on each clip's own similarity (heading, scale), so the clips of one skeleton
    may carry several; the topology does not change with it.

    Args:
        asset_ids: ``(N,)`` the clips' asset ids (a list or an Arrow (chunked) string array).
        skeletons: ``(N,)`` their topology hashes.

    Returns:
        The rig names (``asset`` or ``asset#topology``, in the order of their first clip) and ``(N,)`` the rig
        index of every clip. What is held per clip is an integer code; Python strings are made per rig only.
    """
    table = pa.table({"a": _strings(asset_ids), "r": _strings(skeletons)})
    if table.num_rows == 0:
        return [], np.zeros(0, dtype=np.int64)
    pair = pc.binary_join_element_wise(pc.fill_null(table["a"], ""), pc.fill_null(table["r"], ""), "\t")
    enc = pc.dictionary_encode(pair).combine_chunks()
    codes = enc.indices.to_numpy().astype(np.int64)
    pairs = [p.split("\t", 1) for p in enc.dictionary.to_pylist()]
    per_asset = Counter(a for a, _ in pairs)
    names = [a if per_asset[a] == 1 else f"{a}#{r}" for a, r in pairs]
    # rigs numbered by their first clip, so the plan does not depend on the dictionary's order
    first = np.full(len(pairs), len(codes), dtype=np.int64)
    np.minimum.at(first, codes, np.arange(len(codes)))
    order = np.argsort(first, kind="stable")
    renumber = np.empty_like(order)
    renumber[order] = np.arange(len(order))
    return [names[k] for k in order], renumber[codes]


def _strings(values) -> pa.Array:
    if isinstance(values, pa.ChunkedArray):
        return values.combine_chunks() if values.num_chunks else pa.array([], pa.string())
    return values if isinstance(values, pa.Array) else pa.array(list(values), pa.string())


#: the per-clip features a decision row and the plan carry (the rest stay in the worker)
CLIP_FEATURES = ("legs", "feet", "branch_joints", "arm_ratio", "upright", "stand_ratio", "standing_frames")


@dataclass
class Categories(DatasetStage):
    """One category per rig: carried from metadata where known, else named by the VLM judge, else inferred.

    Attributes:
        ground_tol: a joint this close to the ground (fraction of the body height) touches it.
        min_contact: a joint touching the ground in at least this fraction of the frames is a foot.
        foot_height: feet joined by a tree path below this fraction of the body height are one foot.
        foot_merge: feet closer than this fraction of the body height are one foot (an IK target on a foot).
        leg_rise: a foot is a leg when the body above it rises at least this fraction of the extent.
        wing_ratio: two-legged with arms reaching more than this times the legs: avian.
        upright: two-legged with a body from pelvis to arms rising less than this (sine): avian.
        flat_ratio: legless and flatter than this times the span: aquatic.
        min_chain: a single flat chain of at least this many joints: serpentine.
        stand_frames: the poses a clip is judged on are those at least this fraction of its tallest (the
            clip's 90th percentile of pose height): a clip that ends lying down is judged standing.
        stand_clips: a clip votes for its rig when its standing height is at least this fraction of the rig's
            (the tallest of its clips and its rest pose): a clip spent lying, sitting or crawling does not.
        use_vlm: take the category the vlm_filter judge named (``meta["vlm"]["category"]``) before the heuristic.
    """

    name = "categories"
    changes_columns = ("category", "category_inferred", "category_source")
    ground_tol: float = 0.15
    min_contact: float = 0.1
    foot_height: float = 0.2
    foot_merge: float = 0.02
    leg_rise: float = 0.12
    wing_ratio: float = 1.6
    upright: float = 0.5
    flat_ratio: float = 0.35
    min_chain: int = 5
    stand_frames: float = 0.85
    stand_clips: float = 0.75
    use_vlm: bool = True

    def __post_init__(self):
        super().__post_init__()
        self._rigs: list[dict] | None = None
        self._clips: dict[str, list] = {}

    # -- per clip: features of the poses in which it stands -------------------------------------------
    def _features(self, parents, pos) -> dict[str, float]:
        return pose_features(
            parents,
            pos,
            self.ground_tol,
            self.min_contact,
            self.foot_height,
            self.leg_rise,
            self.wing_ratio,
            self.foot_merge,
        )

    def _label(self, f: dict[str, float]) -> str:
        return infer_category(f, self.wing_ratio, self.upright, self.flat_ratio, self.min_chain)

    def clip_evidence(self, clip: Clip) -> dict:
        """A clip's own label and features, from the poses in which it stands, and its standing height.

        Returns ``{"label", "features", "stand_height"}``: the features of the sampled frames at least
        ``stand_frames`` times the clip's tall poses (90th percentile of the pose heights), and that height in
        the source's units (the standardisation undone, so the clips of one rig compare).
        """
        pos = sampled_positions(clip)
        h = np.ptp(pos[..., 1], axis=1)
        tall = float(np.quantile(h, 0.9))
        keep = h >= self.stand_frames * tall
        f = self._features(clip.skeleton.parents, pos[keep])
        f["standing_frames"] = float(keep.sum())
        return {"label": self._label(f), "features": f, "stand_height": tall / _scale(clip)}

    def rest_evidence(self, clip: Clip) -> dict:
        """The label and features of the rig's rest pose (one frame), and its height in the source's units."""
        pos = clip.skeleton.rest_positions.astype(np.float64)[None]
        f = self._features(clip.skeleton.parents, pos)
        return {"label": self._label(f), "features": f, "stand_height": float(np.ptp(pos[0, :, 1])) / _scale(clip)}

    def infer(self, clip: Clip) -> tuple[str, dict[str, float]]:
        """The inferred category of ``clip`` alone (its standing poses) and the features behind it."""
        ev = self.clip_evidence(clip)
        return ev["label"], ev["features"]

    def evidence(self, clip: Clip) -> dict:
        """What one clip contributes to its rig's decision: a given label, the VLM's, the heuristic's."""
        given = clip.meta.get("category")
        vlm = clip.meta.get("vlm") or {}
        out = {
            "clip_id": clip.clip_id,
            "given": given if given in CATEGORIES else None,
            "unknown": given if given is not None and given not in CATEGORIES else None,
            "vlm": vlm.get("category") if vlm.get("category") in CATEGORIES else None,
            "vlm_confidence": float(vlm["confidence"]) if vlm.get("confidence") is not None else 1.0,
            "vlm_by": f"{vlm.get('judge')} ({vlm.get('model')})",
        }
        if out["given"] is None:
            out.update(self.clip_evidence(clip))
        return out

    # -- per rig: one decision from the evidence of all its clips ----------------------------------------
    def decide(self, name: str, clips: list[dict], rest: dict) -> dict:
        """The category of rig ``name`` from its clips' evidence (:meth:`evidence`) and its rest pose's.

        Order: a label given in metadata (the most common of them), else the VLM judge's (votes weighted by
        confidence), else the heuristic: each clip that stands (``stand_clips``) votes its own label, and the
        rest pose votes too; ties go to the label of the tallest standing voter, the rest pose first.
        Returns the rig's row of the plan: label, source, rule, the deciding clip, the votes and their count.
        """
        given = Counter(c["given"] for c in clips if c["given"])
        if given:
            label = _top(given)
            first = next(c["clip_id"] for c in clips if c["given"] == label)
            return _rig(name, label, "metadata", "metadata", first, given, len(clips), len(clips))
        vlm: Counter[str] = Counter()
        for c in clips:
            if self.use_vlm and c["vlm"]:
                vlm[c["vlm"]] += c["vlm_confidence"]
        if vlm:
            label = _top(vlm)
            first = next(c for c in clips if c["vlm"] == label)
            out = _rig(name, label, "vlm", f"vlm: {first['vlm_by']}", first["clip_id"], vlm, len(clips), len(clips))
            # the confidence behind the label over the clips the judge answered for (one clip: its own)
            out["confidence"] = round(float(vlm[label]) / sum(1 for c in clips if c["vlm"]), 4)
            return out
        ref = max([rest["stand_height"]] + [c["stand_height"] for c in clips])
        voters = [c for c in clips if c["stand_height"] >= self.stand_clips * ref]
        votes = Counter(c["label"] for c in voters)
        votes[rest["label"]] += 1
        label = _top(votes)
        tied = {k for k, v in votes.items() if v == votes[label]}
        if len(tied) > 1:
            label = rest["label"] if rest["label"] in tied else None
            if label is None:
                tallest = max((c for c in voters if c["label"] in tied), key=lambda c: (c["stand_height"], c["label"]))
                label = tallest["label"]
        deciding = next((c["clip_id"] for c in voters if c["label"] == label), "rest_pose")
        rule = "vote of the standing clips and the rest pose"
        if not voters:
            rule = "rest pose: no clip stands"
        elif len(tied) > 1:
            rule = "vote of the standing clips and the rest pose, tie broken by the rest pose or the tallest clip"
        out = _rig(name, label, "heuristic", rule, deciding, votes, len(voters), len(clips))
        out["reference"] = float(ref)
        return out

    # -- the plan and the per-clip labels --------------------------------------------------------------------
    def plan(self, view: DatasetView) -> dict:
        if len(view) == 0:
            return {"rigs": [], "clips": {}}
        with system_memory_pool():
            names, codes = rig_groups(view.reader.read_column("asset_id"), view.reader.read_column("topology_hash"))
        order = np.argsort(codes, kind="stable")  # positions grouped by rig, each group in dataset order
        bounds = np.flatnonzero(np.diff(codes[order])) + 1
        groups = np.split(order, bounds)
        # pieces of about PIECE_CLIPS clips on the run's workers; a large rig falls into several
        pieces, piece, size = [], [], 0
        for g in groups:
            for start in range(0, len(g), PIECE_CLIPS):
                part = g[start : start + PIECE_CLIPS]
                piece.append((int(codes[part[0]]), part.tolist()))
                size += len(part)
                if size >= PIECE_CLIPS:
                    pieces.append(piece)
                    piece, size = [], 0
        pieces += [piece] if piece else []
        clips = view.clips()
        found = view.map(_piece_evidence, [(self, clips, p) for p in pieces])
        per_rig: list[list[dict]] = [[] for _ in names]
        rests: list[dict | None] = [None] * len(names)
        for part in found:
            for rig, rest, evs in part:
                per_rig[rig].extend(evs)
                rests[rig] = rests[rig] if rests[rig] is not None else rest
        rigs, clips = [], {}
        for k, name in enumerate(names):
            evs = sorted(per_rig[k], key=lambda e: e["position"])
            if not evs:  # no clip of the rig could be read: apply drops each with its reason
                rigs.append(_rig(name, None, None, "no readable clip", None, Counter(), 0, 0))
                continue
            rigs.append(self.decide(name, evs, rests[k]))
            for e in evs:
                clips[e["clip_id"]] = _clip_row(k, e, rigs[-1])
        return {"rigs": rigs, "clips": clips}

    def planned_drops(self, plan):
        return []

    def prepare(self, plan):
        self._rigs = plan["rigs"]
        self._clips = plan["clips"]

    def apply(self, clip: Clip):
        row = self._clips.get(clip.clip_id) if self._rigs is not None else None
        if row is None:  # outside a run (a clip on its own, or one the plan never saw): a rig of one clip
            ev = self.evidence(clip)
            rig = self.decide(clip.asset_id, [ev], self.rest_evidence(clip))
            row = _clip_row(0, ev, rig)
        else:
            rig = self._rigs[row[0]]
        return self._label_clip(clip, row, rig)

    def _label_clip(self, clip: Clip, row: list, rig: dict):
        label, source = rig["label"], rig["source"]
        given = clip.meta.get("category")
        update = {"category": label, "category_inferred": source != "metadata", "category_source": source}
        if given == label and source == "metadata":  # the clip's own label is its rig's: kept as it came
            update = {}
            if clip.meta.get("category_inferred") is None:
                update["category_inferred"] = False
            if clip.meta.get("category_source") is None:
                update["category_source"] = "heuristic" if clip.meta.get("category_inferred") else "metadata"
            return (clip.replace(meta_update=update), None) if update else clip
        out = clip.replace(meta_update=update)
        metrics = {f"clip_{k}": float(v) for k, v in zip(CLIP_FEATURES, row[2:], strict=True) if v is not None}
        metrics.update({f"rig_votes_{k}": float(v) for k, v in rig["votes"].items()})
        metrics.update({"rig_clips": float(rig["clips"]), "rig_voters": float(rig["voters"])})
        own = f"this clip alone: {row[1]}" if row[1] else "this clip: no evidence of its own"
        why = (
            f"{label}: rig {rig['rig']} ({rig['clips']} clips) by {rig['rule']}, decided by {rig['decided_by']}; {own}"
        )
        if given is not None and given not in CATEGORIES:
            return out, "category_unknown_label", f"label {given!r} is not one of the eight; {why}", metrics
        reason = {"metadata": "category_rig", "vlm": "category_vlm", "heuristic": "category_inferred"}[source]
        if source == "vlm" and rig.get("confidence") is not None:
            metrics["confidence"] = rig["confidence"]
        return out, reason, why, metrics


def _scale(clip: Clip) -> float:
    return float((clip.meta.get("standardise") or {}).get("scale", 1.0)) or 1.0


def _top(votes: Counter) -> str:
    """The label with most votes (alphabetical among equals, so the plan is deterministic)."""
    return min(votes, key=lambda k: (-votes[k], k))


def _rig(name, label, source, rule, decided_by, votes, voters, clips) -> dict:
    """A rig's row of the plan."""
    return {
        "rig": name,
        "label": label,
        "source": source,
        "rule": rule,
        "decided_by": decided_by,
        "votes": {k: round(float(v), 4) for k, v in sorted(votes.items())},
        "voters": voters,
        "clips": clips,
    }


def _clip_row(rig: int, ev: dict, decision: dict) -> list:
    """A clip's row of the plan: ``[rig, own label, *CLIP_FEATURES]`` (None where the clip had no heuristic)."""
    f = ev.get("features")
    if f is None:
        return [rig, ev.get("given") or ev.get("vlm"), *([None] * len(CLIP_FEATURES))]
    ref = max(decision.get("reference", 0.0), 1e-12)
    extra = {"stand_ratio": round(ev["stand_height"] / ref, 4) if decision.get("reference") else None}
    vals = [round(float(f[k]), 4) if k in f else extra.get(k) for k in CLIP_FEATURES]
    return [rig, ev["label"], *vals]


def _piece_evidence(work) -> list[tuple[int, dict | None, list[dict]]]:
    """The evidence of the clips of a piece of rigs (in a worker or in the driver): ``(rig, rest, clips)``."""
    stage, reader, piece = work
    out = []
    for rig, positions in piece:
        evs, rest = [], None
        for p in positions:
            try:
                clip = reader.clip(int(p))
                if rest is None:  # cheap (one pose): every piece has it, the rig's first piece's is used
                    rest = stage.rest_evidence(clip)
                ev = stage.evidence(clip)
            except Exception as e:  # one bad clip never stops the plan: apply drops it with its reason
                log.warning("categories: clip at %d of rig %d skipped by the plan: %s", p, rig, e)
                continue
            ev["position"] = int(p)
            evs.append(ev)
        out.append((rig, rest, evs))
    return out

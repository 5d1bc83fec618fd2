"""Stage 1, kinematic tree validation (the paper's Sec. 3.1, step 1).

The stage reads the raw arrays of each row, before the data model renormalises anything, so it sees the
values as ingested. Reason codes (drops): ``bad_shape``, ``no_frames``, ``bad_fps``, ``too_few_joints``,
``too_many_joints``, ``no_root``, ``multiple_roots`` (a disconnected forest), ``bad_parent_index``,
``cyclic_hierarchy``, ``non_finite``, ``not_unit_quaternion``, ``bad_skin_weight``. Changes:
``renormalised_quaternions`` (norm drift above ``report_drift`` but within ``unit_tolerance``) and
``reordered_joints`` (a valid tree whose joints were not topologically sorted: re-indexed parents first).
Every kept clip gets ``meta["source_joints"]`` (the identity unless re-indexed).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from mobjaverse import records
from mobjaverse.data import Clip, Motion, Provenance, Skeleton

from ..base import Drop, Transform


def tree_order(parents: np.ndarray) -> np.ndarray:
    """Validate a raw parent array and return a topological joint order (root first, breadth first).

    Raises:
        Drop: ``no_root``, ``multiple_roots``, ``bad_parent_index`` or ``cyclic_hierarchy``.
    """
    parents = np.asarray(parents, dtype=np.int64)
    j = len(parents)
    roots = np.nonzero(parents < 0)[0]
    if np.any(parents < -1) or np.any(parents >= j):
        raise Drop("bad_parent_index", f"parent indices outside [-1, {j})")
    if len(roots) == 0:
        raise Drop("no_root", "no joint has parent -1 (every joint is in a cycle or chain of cycles)")
    if len(roots) > 1:
        raise Drop("multiple_roots", f"skeleton is disconnected: {len(roots)} roots", {"roots": len(roots)})
    kids: list[list[int]] = [[] for _ in range(j)]
    for c, p in enumerate(parents.tolist()):
        if p >= 0:
            kids[p].append(c)
    order = [int(roots[0])]
    for k in order:  # grows while iterating: breadth-first walk from the root
        order.extend(kids[k])
    if len(order) < j:
        raise Drop(
            "cyclic_hierarchy",
            f"{j - len(order)} joints are on a cycle, unreachable from the root",
            {"unreachable": j - len(order)},
        )
    if parents[0] == -1 and np.all(parents[1:] < np.arange(1, j)):
        return np.arange(j)  # already topologically sorted: keep the ingested order
    return np.asarray(order, dtype=np.int64)


def _unit(q: np.ndarray, name: str, tol: float) -> tuple[np.ndarray, float]:
    n = np.sqrt(np.einsum("...i,...i->...", q, q, dtype=np.float64))
    drift = float(np.abs(n - 1).max()) if n.size else 0.0
    if drift > tol:
        bad = int((np.abs(n - 1) > tol).sum())
        raise Drop(
            "not_unit_quaternion",
            f"{name}: {bad} quaternions off unit norm (max |n-1| = {drift:.3g})",
            {"max_norm_drift": drift, "count": bad},
        )
    return q / n[..., None], drift


@dataclass
class ValidateTree(Transform):
    """Keep kinematic trees with ``min_joints <= J <= max_joints``, one root, no cycles, finite unit values.

    Attributes:
        min_joints, max_joints: the joint-count window (the paper's [2, 128]).
        unit_tolerance: quaternions with ``|norm - 1|`` above this are garbage (dropped).
        report_drift: renormalisation larger than this is logged as a change.
    """

    name = "validate_tree"
    min_joints: int = 2
    max_joints: int = 128
    unit_tolerance: float = 0.01
    report_drift: float = 1e-5

    def row_to_clip(self, row):
        try:
            row = records.decode(row)
        except (ValueError, TypeError) as e:
            raise Drop("bad_shape", f"array columns do not match num_joints/num_frames: {e}") from None
        j = int(row["num_joints"])
        parents = np.asarray(row["parents"], dtype=np.int64)
        if len(parents) != j:
            raise Drop("bad_shape", f"{len(parents)} parents for num_joints={j}")
        if j < self.min_joints:
            raise Drop("too_few_joints", f"{j} joints < {self.min_joints}", {"num_joints": j})
        if j > self.max_joints:
            raise Drop("too_many_joints", f"{j} joints > {self.max_joints}", {"num_joints": j})
        if int(row["num_frames"]) < 1:
            raise Drop("no_frames", "motion has no frames")
        fps = row["fps"]
        if fps is None or not np.isfinite(fps) or fps <= 0:
            raise Drop("bad_fps", f"fps is {fps}")
        order = tree_order(parents)
        arrays = {
            k: np.asarray(row[k])
            for k in ("rest_positions", "rest_rotations", "rotations", "offsets", "joint_skin_weight")
        }
        for k, a in arrays.items():
            # the float64 sum of finite float32 values cannot overflow: it is finite exactly when they all are
            if not np.isfinite(a.sum(dtype=np.float64)):
                raise Drop("non_finite", f"{k} holds {int((~np.isfinite(a)).sum())} NaN or infinite values")
        if np.any(arrays["joint_skin_weight"] < 0):
            raise Drop("bad_skin_weight", "negative joint skin weight")
        rest_rot, d1 = _unit(arrays["rest_rotations"], "rest_rotations", self.unit_tolerance)
        rot, d2 = _unit(arrays["rotations"], "rotations", self.unit_tolerance)
        changes, metrics = [], {"max_norm_drift": max(d1, d2)}
        if max(d1, d2) > self.report_drift:
            changes.append("renormalised_quaternions")
        reordered = bool(np.any(order != np.arange(j)))
        if reordered:
            changes.append("reordered_joints")
        new_index = np.empty(j, dtype=np.int64)
        new_index[order] = np.arange(j)
        new_parents = np.array([-1 if parents[o] < 0 else new_index[parents[o]] for o in order], dtype=np.int32)
        names = row.get("joint_names")
        names = tuple(names[o] for o in order) if names is not None and any(names) else None
        if reordered:
            rest_rot, rot = rest_rot[order], rot[:, order]
            arrays = {k: (a[:, order] if k in ("rotations", "offsets") else a[order]) for k, a in arrays.items()}
        skel = Skeleton(new_parents, rest_rot, arrays["rest_positions"], names)
        motion = Motion(fps, rot, arrays["offsets"])
        meta = json.loads(row["meta_json"]) if row.get("meta_json") else {}
        for k in ("category", "category_inferred", "category_source", "split"):
            if row.get(k) is not None:
                meta[k] = row[k]
        if row.get("source_frames") is not None:
            meta["source_frames"] = np.array(row["source_frames"])
        src = np.asarray(meta.get("source_joints", np.arange(j)), dtype=np.int64)
        if src.shape != (j,):
            raise Drop("bad_shape", f"meta source_joints has {src.shape} entries for {j} joints")
        meta["source_joints"] = src[order].tolist()
        prov = Provenance(
            row["source_path"], row["sha256"], row["source_format"], row.get("licence"), row.get("source_fps")
        )
        clip = Clip(
            row["clip_id"], row["asset_id"], row["clip_name"], skel, motion, prov, arrays["joint_skin_weight"], meta
        )
        self._pending = (changes, metrics)
        return clip

    def transform(self, clip: Clip):
        changes, metrics = self._pending
        if not changes:
            return clip  # the same object: unchanged, no decision row
        msg = ", ".join(changes)
        if "renormalised_quaternions" in changes:
            msg += f" (max |n-1| = {metrics['max_norm_drift']:.3g})"
        return clip.replace(), "+".join(changes), msg, metrics

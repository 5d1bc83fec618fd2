"""Motion standardisation (the paper's Sec. 3.1, step 2): unit scale, root over the origin, ground, heading.

One similarity ``x' = s R x + t`` per clip (see :mod:`mobjaverse_pipelines.rig` for how it acts on rest pose and
motion), chosen as follows:

1. ``R``, a turn about +Y (up) that points the heading along +Z. ``heading``: ``trajectory`` uses the
   root's horizontal displacement from the first to the last frame; ``root`` uses the root's first-frame
   orientation relative to its rest orientation applied to +Z (the rest pose is taken to face +Z, the glTF
   convention); ``auto`` uses the trajectory when the root travels at least ``min_travel`` times the
   clip's extent, else the root; ``none`` keeps the heading.
2. ``s``: the largest side of the bounding box over **all frames** becomes 1. ``bbox: joints`` boxes the
   joint positions; ``bbox: mesh`` boxes the skinned mesh of the clip's asset (from the ingest's asset
   table, skin remapped onto the curated skeleton), falling back to joints for assets without a mesh.
3. ``t``: the first-frame root goes over the origin (x = z = 0) and the lowest point over all frames
   (joints or mesh, as for the box) to y = 0.

What was applied is stored in ``meta["standardise"]`` (``scale``, ``rotation`` (w, x, y, z),
``translation``, ``bbox``, ``heading``); :func:`mobjaverse.rig.unstandardise` undoes it.
Reason code: ``standardised`` (change; metrics ``scale``, ``yaw_degrees``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mobjaverse import kinematics, quat
from mobjaverse.data import Clip
from mobjaverse_schemas import layout

from ..base import Transform
from ..rig import asset_for_clip, similarity_clip

log = logging.getLogger(__name__)

HEADINGS = ("auto", "trajectory", "root", "none")


def yaw_to_z(direction: np.ndarray) -> tuple[np.ndarray, float]:
    """The quaternion turning the horizontal part of ``direction`` onto +Z, and its angle in degrees."""
    theta = float(np.arctan2(direction[0], direction[2]))
    return quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.array(-theta)), float(np.degrees(-theta))


def skinned_points(asset, clip: Clip, max_vertices: int = 512) -> np.ndarray | None:
    """``(T, N, 3)`` skinned positions of up to ``max_vertices`` vertices of the clip's asset, or None."""
    curated = asset_for_clip(asset, clip.replace(meta={k: v for k, v in clip.meta.items() if k != "standardise"}))
    if curated.mesh is None or curated.skin is None or len(curated.mesh.vertices) == 0:
        return None
    n = len(curated.mesh.vertices)
    idx = np.linspace(0, n - 1, min(n, max_vertices)).astype(np.int64)
    s = clip.skeleton
    m_star, p_star = clip.world()
    mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, m_star, p_star)  # (T, J, 4, 4)
    w = curated.skin.weights[idx].astype(np.float64)  # (N, K)
    j = curated.skin.joints[idx]  # (N, K)
    v = np.concatenate([curated.mesh.vertices[idx].astype(np.float64), np.ones((len(idx), 1))], axis=-1)
    blended = np.einsum("nk,tnkab->tnab", w, mats[:, j])  # (T, N, 4, 4)
    out = np.einsum("tnab,nb->tna", blended, v)[..., :3]
    unskinned = w.sum(-1) <= 0
    out[:, unskinned] = v[unskinned, :3]
    return out


@dataclass
class Standardise(Transform):
    """Scale to a unit bounding box, put the first-frame root over the origin and the ground at y = 0, face +Z.

    Attributes:
        bbox: ``joints`` or ``mesh`` (what the box, and the ground, are measured on).
        heading: ``auto``, ``trajectory``, ``root`` or ``none``.
        min_travel: for ``auto``, the root displacement (fraction of extent) that makes the trajectory count.
        max_vertices: vertices sampled for the mesh box.
    """

    name = "standardise"
    bbox: str = "joints"
    heading: str = "auto"
    min_travel: float = 0.1
    max_vertices: int = 512

    def __post_init__(self):
        super().__post_init__()
        if self.bbox not in ("joints", "mesh"):
            raise ValueError(f"{self.name}: bbox must be joints or mesh, got {self.bbox!r}")
        if self.heading not in HEADINGS:
            raise ValueError(f"{self.name}: heading must be one of {HEADINGS}, got {self.heading!r}")
        self._assets = None

    def setup(self, context):
        super().setup(context)
        if self.bbox == "mesh" and layout.table_dir(context.source_dir, layout.ASSETS).is_dir():
            from mobjaverse.shards import ShardReader

            self._assets = ShardReader(context.source_dir, "assets")

    def _points(self, clip: Clip, joints: np.ndarray) -> tuple[np.ndarray, str]:
        if self.bbox == "mesh" and self._assets is not None:
            try:
                pts = skinned_points(self._assets.asset(clip.asset_id), clip, self.max_vertices)
            except KeyError:
                pts = None
            if pts is not None:
                return np.concatenate([pts, joints], axis=1), "mesh"
        return joints, "joints"

    def _heading(self, clip: Clip, m_star: np.ndarray, p_star: np.ndarray, extent: float):
        root = p_star[:, 0]
        travel = root[-1] - root[0]
        travel[1] = 0
        use = self.heading
        if use == "auto":
            use = "trajectory" if np.linalg.norm(travel) >= self.min_travel * extent else "root"
        if use == "trajectory" and np.linalg.norm(travel) > 1e-9:
            return (*yaw_to_z(travel), "trajectory")
        if use == "root":
            facing = quat.mul(m_star[0, 0], quat.conj(clip.skeleton.rest_rotations[0].astype(np.float64)))
            fwd = quat.rotate(facing, np.array([0.0, 0.0, 1.0]))
            if np.hypot(fwd[0], fwd[2]) > 1e-6:
                return (*yaw_to_z(fwd), "root")
        return quat.identity((), np.float64), 0.0, "none"

    def transform(self, clip: Clip):
        m_star, p_star = clip.world()
        pts, source = self._points(clip, p_star)
        xyz = np.ascontiguousarray(pts.reshape(-1, 3).T)  # (3, N): reductions along rows are ~10x faster
        extent = float((xyz.max(axis=1) - xyz.min(axis=1)).max())
        if not extent > 0:
            extent = 1.0
        rot, yaw, heading = self._heading(clip, m_star, p_star, extent)
        turned = quat.to_matrix(rot) @ xyz  # (3, N), one 3x3 for every point
        lo, hi = turned.min(axis=1), turned.max(axis=1)
        size = float((hi - lo).max())
        scale = 1.0 / size if size > 1e-12 else 1.0
        root0 = scale * quat.rotate(rot, p_star[0, 0])
        trans = np.array([-root0[0], -scale * float(lo[1]), -root0[2]])
        out = similarity_clip(clip, scale, rot, trans)
        total_s, total_r, total_t = scale, rot, trans
        prev = clip.meta.get("standardise")
        if prev is not None:  # standardised twice: store the composition, so one inverse still undoes all
            total_s = scale * prev["scale"]
            total_r = quat.mul(rot, np.asarray(prev["rotation"]))
            total_t = scale * quat.rotate(rot, np.asarray(prev["translation"])) + trans
        std = {
            "scale": float(total_s),
            "rotation": [float(x) for x in total_r],
            "translation": [float(x) for x in total_t],
            "bbox": source,
            "heading": heading,
        }
        out = out.replace(meta_update={"standardise": std})
        return (
            out,
            "standardised",
            f"scale {scale:.4g}, yaw {yaw:.1f} deg ({heading}), box of {source}",
            {"scale": scale, "yaw_degrees": yaw},
        )

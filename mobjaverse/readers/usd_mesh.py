"""The skinned surface of one UsdSkel skeleton: every bound mesh prim merged into one mesh and one skin.

For each skinned prim (a ``UsdSkel.SkinningQuery``) this reads the points, triangulates the polygons,
expands joint influences to one row per point (``constant`` interpolation is one row for the whole prim;
``elementSize`` is the number of influences per point), maps the prim's own ``skel:joints`` order onto the
skeleton's, and moves the points through the geometry bind transform into the skeleton's bind space.
The caller then applies the skeleton's placement and the stage's axis and unit conversion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom

from .base import IngestError, Limits


@dataclass
class SkinnedSurface:
    """Merged geometry in skeleton bind space (before the stage conversion).

    Attributes:
        points: ``(N, 3)`` float64 rest points after each prim's geometry bind transform.
        faces: ``(F, 3)`` int32 triangles.
        uvs: ``(N, 2)`` texture coordinates, or None unless every prim has per-point ``st``.
        joints: ``(N, K)`` int64 influences as indices into the skeleton's USD joint order.
        weights: ``(N, K)`` float64 weights as authored.
        prims: per merged prim, ``{"path", "start", "count"}`` (its rows in ``points``).
        methods: skinning methods named by the prims (``classicLinear``, ``dualQuaternion``).
        blend_shapes: whether any prim carries blend shapes (not part of our representation).
    """

    points: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None
    joints: np.ndarray
    weights: np.ndarray
    prims: list[dict] = field(default_factory=list)
    methods: list[str] = field(default_factory=list)
    blend_shapes: bool = False


def _triangulate(counts: np.ndarray, indices: np.ndarray, num_points: int, prim: str, path) -> np.ndarray:
    """Fan-triangulate polygons given as ``faceVertexCounts`` / ``faceVertexIndices``."""
    if np.any(counts < 0) or counts.sum() != len(indices):
        raise IngestError(
            "bad_mesh",
            f"{prim}: faceVertexCounts sum to {int(counts.sum())}, faceVertexIndices has {len(indices)}",
            path,
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= num_points):
        raise IngestError("bad_face_index", f"{prim}: faceVertexIndices outside [0, {num_points})", path)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    tris = []
    for k in range(3, int(counts.max(initial=0)) + 1):
        sel = counts >= k  # polygons that have a k-th corner contribute the triangle (0, k-2, k-1)
        s = starts[sel]
        tris.append(np.stack([indices[s], indices[s + k - 2], indices[s + k - 1]], axis=-1))
    if not tris:
        return np.zeros((0, 3), np.int32)
    return np.concatenate(tris).astype(np.int32)


def _point_uvs(prim, num_points: int) -> np.ndarray | None:
    """``primvars:st`` when it holds one value per point (vertex or varying interpolation)."""
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    if not pv or not pv.HasValue():
        return None
    if pv.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return None
    st = pv.ComputeFlattened(Usd.TimeCode.Default())
    if st is None:
        return None
    st = np.asarray(st, np.float64).reshape(-1, 2) if len(st) else np.zeros((0, 2))
    return st if len(st) == num_points else None


def skinned_surface(
    skinning_queries, joint_order: list[str], time, limits: Limits, path, warnings: list[str]
) -> SkinnedSurface | None:
    """Merge the mesh prims bound to one skeleton.

    Args:
        skinning_queries: the ``UsdSkel.SkinningQuery`` of each prim bound to the skeleton.
        joint_order: the skeleton's joint tokens (its USD order).
        time: ``Usd.TimeCode`` at which rest points and bind transforms are read.
        limits: caps on vertices and faces.
        path: the source file, for errors.
        warnings: where skipped prims are reported.

    Returns:
        The merged surface, or None when no prim bound to the skeleton is a usable polygon mesh.
    """
    index_of = {tok: j for j, tok in enumerate(joint_order)}
    pts, faces, uvs, joints, weights, prims, methods = [], [], [], [], [], [], set()
    blend_shapes = False
    total_v = total_f = 0
    for sq in skinning_queries:
        prim = sq.GetPrim()
        name = str(prim.GetPath())
        blend_shapes |= bool(sq.HasBlendShapes())
        if not prim.IsA(UsdGeom.Mesh):
            warnings.append(f"{name} ({prim.GetTypeName()}) is skinned but is not a polygon mesh; skipped")
            continue
        mesh = UsdGeom.Mesh(prim)
        p = mesh.GetPointsAttr().Get(time)
        n = 0 if p is None else len(p)
        if n == 0:
            warnings.append(f"{name} has no points; skipped")
            continue
        p = np.asarray(p, np.float64).reshape(n, 3)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(time) or [], np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time) or [], np.int64)
        tri = _triangulate(counts, indices, n, name, path)
        total_v += n
        total_f += len(tri)
        if total_v > limits.max_vertices or total_f > limits.max_faces:
            raise IngestError(
                "too_large", f"skinned meshes exceed {limits.max_vertices} vertices or {limits.max_faces} faces", path
            )
        infl = sq.ComputeVaryingJointInfluences(n, time)
        if not infl or infl[0] is None or len(infl[0]) == 0:
            warnings.append(f"{name}: joint influences could not be computed; skipped")
            continue
        k = len(infl[0]) // n
        ji = np.asarray(infl[0], np.int64).reshape(n, k)
        jw = np.asarray(infl[1], np.float64).reshape(n, k)
        local = sq.GetJointOrder()
        if local:  # the prim's skel:joints: its indices count in this order, not the skeleton's
            missing = [str(t) for t in local if str(t) not in index_of]
            if missing:
                warnings.append(f"{name}: skel:joints names joints the skeleton lacks ({missing[:3]}); skipped")
                continue
            remap = np.array([index_of[str(t)] for t in local], np.int64)
            if ji.size and (ji.min() < 0 or ji.max() >= len(remap)):
                raise IngestError(
                    "bad_joint_index", f"{name}: jointIndices outside its {len(remap)} skel:joints", path
                )
            ji = remap[ji]
        elif ji.size and (ji.min() < 0 or ji.max() >= len(joint_order)):
            raise IngestError(
                "bad_joint_index", f"{name}: jointIndices outside the skeleton's {len(joint_order)} joints", path
            )
        gb = np.asarray(sq.GetGeomBindTransform(time), np.float64).T  # Gf is row-vector: transpose to column
        p = p @ gb[:3, :3].T + gb[:3, 3]
        faces.append(tri + sum(len(a) for a in pts))
        prims.append({"path": name, "start": int(sum(len(a) for a in pts)), "count": n})
        pts.append(p)
        uvs.append(_point_uvs(prim, n))
        joints.append(ji)
        weights.append(jw)
        methods.add(str(sq.GetSkinningMethod()))
    if not pts:
        return None
    kmax = max(a.shape[1] for a in joints)
    pad = [
        (np.pad(j, ((0, 0), (0, kmax - j.shape[1]))), np.pad(w, ((0, 0), (0, kmax - w.shape[1]))))
        for j, w in zip(joints, weights, strict=True)
    ]
    return SkinnedSurface(
        points=np.concatenate(pts),
        faces=np.concatenate(faces).astype(np.int32),
        uvs=None if any(u is None for u in uvs) else np.concatenate(uvs),
        joints=np.concatenate([j for j, _ in pad]),
        weights=np.concatenate([w for _, w in pad]),
        prims=prims,
        methods=sorted(methods),
        blend_shapes=blend_shapes,
    )

"""USD reader (usd-core): UsdSkel skeletons, their animation, skinned meshes and skin weights.

Each ``UsdSkel.Skeleton`` becomes one :class:`~mobjaverse.data.Asset` and one :class:`~mobjaverse.data.Clip`.
The conversion to docs/conventions.md, in column-vector 4x4 matrices (Gf matrices are row-vector and are
transposed at the boundary):

- ``C`` is the stage conversion: ``metersPerUnit`` scale, and for ``upAxis = Z`` the rotation
  ``(x, y, z) -> (x, z, -y)`` to Y up. It is applied to every position, frame and point.
- Rest frames ``(m, p)``: ``C · L(t0) · bindTransforms[j]``, where ``L`` is the skeleton prim's
  local-to-world and ``t0`` the start time code. UsdSkel skins in skeleton space with the bind transforms
  (its "world space at bind time") and then places the result with ``L``; putting ``L(t0)`` into the rest
  frames keeps that maths and makes an unmoved skeleton's motion the identity.
- Posed frames ``(m*, p*)`` at time ``t``: ``C · L(t) · ComputeJointSkelTransforms(t)[j]``; the analytic IK
  turns them into ``(r, o)``, so forward kinematics reproduces every joint's world position exactly.
  Scale in these matrices is not part of the representation: positions stay exact, rotations keep the
  orthonormal part.
- Rest mesh: ``C · L(t0) · geomBindTransform · points`` of every skinned mesh prim, merged, so
  ``G* · G⁻¹`` linear blend skinning reproduces UsdSkel's classic linear skinning.

Joints are re-ordered parents-first; a skeleton whose joints form a forest gets one synthetic root (the
skeleton prim's own frame). Blend shapes and non-mesh skinned prims (curves, spheres, ...) are ignored
with a warning; dual-quaternion skinning is recorded in ``Asset.meta["skinning_method"]``.
Layers are checked before the stage is composed (:mod:`.usd_layers`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

try:
    from pxr import Tf, Usd, UsdGeom, UsdSkel
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError("reading USD needs usd-core: install the `usd` extra (pip install 'mobjaverse[usd]')") from e

from .. import kinematics, quat
from ..data import Asset, Clip, InvalidData, Mesh, Motion, Provenance, ReadResult, Skeleton, Skin
from ..quat import Z_UP_TO_Y_UP
from .base import (
    DEFAULT_LIMITS,
    IngestError,
    Limits,
    asset_id,
    check_file,
    clip_id,
    sample_grid,
    sha256_file,
)
from .scene import rest_from_matrices
from .usd_layers import check_layer_stack, pxr_message
from .usd_mesh import skinned_surface

log = logging.getLogger(__name__)

#: Name given to the joint added above a forest of root joints.
SYNTHETIC_ROOT = "__skeleton_root__"


class _Skip(Exception):
    """A skeleton that is left out (the file fails with this reason only if every skeleton is)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
        self.message = message


def _columns(m) -> np.ndarray:
    """Gf matrix or matrix array (row-vector convention) to column-vector numpy ``(..., 4, 4)``."""
    return np.swapaxes(np.asarray(m, dtype=np.float64), -1, -2)


def stage_conversion(stage, path) -> tuple[np.ndarray, str, float]:
    """The ``(4, 4)`` matrix taking stage coordinates to Y up metres, with the up axis and metres per unit."""
    up = str(UsdGeom.GetStageUpAxis(stage))
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(mpu) and mpu > 0):
        raise IngestError("bad_units", f"metersPerUnit is {mpu}", path)
    c = np.eye(4)
    if up == "Z":
        c[:3, :3] = Z_UP_TO_Y_UP
    elif up != "Y":
        raise IngestError("bad_units", f"upAxis {up!r} is neither Y nor Z", path)
    c[:3, :3] *= mpu
    return c, up, mpu


def parents_first(parents: np.ndarray, path, name: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """Order joints parents-first (depth-first, children in source order) and give a forest one root.

    Args:
        parents: ``(J,)`` parent index of each joint in USD order, ``-1`` for roots.

    Returns:
        ``(order, new_parents, synthetic)``: ``order[k]`` is the USD index of new joint ``k`` (``-1`` for the
        synthetic root, which is added as joint 0 when there are several roots).
    """
    n = len(parents)
    if np.any((parents < -1) | (parents >= n)) or np.any(parents == np.arange(n)):
        raise IngestError("bad_hierarchy", f"skeleton {name}: parent indices outside [0, {n})", path)
    children: list[list[int]] = [[] for _ in range(n)]
    roots = []
    for j, p in enumerate(parents):
        (roots if p < 0 else children[p]).append(j)
    synthetic = len(roots) > 1
    order = [-1] if synthetic else []
    stack = roots[::-1]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j][::-1])
    if len(order) - synthetic != n:
        raise IngestError(
            "cyclic_hierarchy",
            f"skeleton {name}: {n - len(order) + synthetic} joints are in a cycle or unreachable from a root",
            path,
        )
    order = np.array(order, np.int64)
    new_index = {int(old): k for k, old in enumerate(order)}
    new_parents = np.array(
        [
            -1 if old < 0 else (new_index[int(parents[old])] if parents[old] >= 0 else (0 if synthetic else -1))
            for old in order
        ],
        np.int32,
    )
    return order, new_parents, synthetic


def _not_rigid(g: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether any of ``(N, 4, 4)`` has non-uniform scale, shear or a mirror in its linear part."""
    sv = np.linalg.svd(g[..., :3, :3], compute_uv=False)
    uneven = sv.max(-1) > sv.min(-1) * (1 + tol)
    return bool(np.any(uneven) or np.any(np.linalg.det(g[..., :3, :3]) <= 0))


def _time_range(stage, anim) -> tuple[float, float]:
    """The stage's authored time code range, else the animation's own samples, else the start alone."""
    if stage.HasAuthoredTimeCodeRange():
        return float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    samples = list(anim.GetJointTransformTimeSamples()) if anim else []
    if samples:
        return float(min(samples)), float(max(samples))
    start = float(stage.GetStartTimeCode())
    return start, start


def _skinning_targets(stage, cache, predicate) -> dict[str, list]:
    """Skeleton path -> the skinning queries of the prims bound to it, over every SkelRoot."""
    out: dict[str, list] = {}
    for prim in stage.Traverse(predicate):
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            cache.Populate(root, predicate)
            for binding in cache.ComputeSkelBindings(root, predicate):
                out.setdefault(str(binding.GetSkeleton().GetPath()), []).extend(binding.GetSkinningTargets())
    return out


def _open_stage(path: Path):
    root_layer = check_layer_stack(path)
    try:
        stage = Usd.Stage.Open(root_layer, Usd.Stage.LoadAll)
    except Tf.ErrorException as e:
        raise IngestError("parse_error", f"stage does not compose: {pxr_message(e)}", path) from e
    if stage is None:
        raise IngestError("parse_error", "USD could not open the stage", path)
    return stage


def read_usd(path, *, fps: float = 30.0, limits: Limits = DEFAULT_LIMITS, sample_times=None) -> ReadResult:
    """Read every UsdSkel skeleton of a USD file as an asset with one clip.

    Args:
        path: a .usd, .usda, .usdc or .usdz file.
        fps: target frame rate; the stage's time code range is resampled to it.
        limits: caps on untrusted input.
        sample_times: optional ``(T,)`` sample times in seconds from the stage's ``startTimeCode``
            (time code ``start + t * timeCodesPerSecond``), instead of the ``fps`` grid.

    Returns:
        One asset and one clip per skeleton, and the warnings met on the way.

    Raises:
        IngestError: ``no_skeleton`` for a file with no skeleton (meshes only, or nothing), ``uri_escape`` for a
            layer pointing outside the file's folder, ``parse_error``, ``too_large`` and others naming the file.
    """
    path = Path(path)
    check_file(path, limits)
    try:
        str(path.resolve()).encode("utf-8")
    except UnicodeEncodeError:
        # pxr takes paths as UTF-8 text and cannot be given other bytes, nor can its layers be read from a
        # renamed copy without breaking the paths they name relative to their folder
        raise IngestError(
            "unsupported_name",
            "USD (pxr) opens only files whose path is UTF-8; rename the file or its folder to read it",
            path,
        ) from None
    stage = _open_stage(path)
    sha = sha256_file(path)
    conv, up, mpu = stage_conversion(stage, path)
    predicate = Usd.TraverseInstanceProxies()
    skeletons, meshes = [], 0
    for k, prim in enumerate(stage.Traverse(predicate)):
        if k >= limits.max_nodes:
            raise IngestError("too_large", f"more than {limits.max_nodes} prims", path)
        if prim.IsA(UsdSkel.Skeleton):
            skeletons.append(prim)
        elif prim.IsA(UsdGeom.Mesh):
            meshes += 1
    if not skeletons:
        what = f"{meshes} meshes but no" if meshes else "no meshes and no"
        raise IngestError("no_skeleton", f"the stage has {what} UsdSkel skeleton", path)
    cache = UsdSkel.Cache()
    targets = _skinning_targets(stage, cache, predicate)
    result = ReadResult()
    extracted = []
    skipped: list[_Skip] = []
    for prim in skeletons:
        try:
            extracted.append(
                _read_skeleton(
                    stage,
                    cache,
                    prim,
                    targets.get(str(prim.GetPath()), []),
                    conv,
                    fps,
                    limits,
                    sample_times,
                    path,
                    result.warnings,
                )
            )
        except _Skip as e:
            skipped.append(e)
            result.warnings.append(f"{e.message}; skipped")
        except InvalidData as e:
            raise IngestError(e.reason, f"skeleton {prim.GetPath()}: {e.message}", path) from e
        except Tf.ErrorException as e:
            raise IngestError("parse_error", f"skeleton {prim.GetPath()}: {pxr_message(e)}", path) from e
    if not extracted:
        raise IngestError(skipped[0].reason, skipped[0].message, path)
    for k, (skel, motion, mesh, skin, ameta, cmeta, name) in enumerate(extracted):
        aid = asset_id(sha, k, len(extracted))
        prov = Provenance(str(path), sha, path.suffix.lower().lstrip("."), None, float(stage.GetTimeCodesPerSecond()))
        asset = Asset(aid, skel, prov, mesh, skin, {**ameta, "up_axis": up, "meters_per_unit": mpu})
        result.assets.append(asset)
        result.clips.append(Clip(clip_id(aid, 0), aid, name, skel, motion, prov, asset.joint_skin_weight, cmeta))
    for w in result.warnings:
        log.debug("%s: %s", path, w)
    return result


def _read_skeleton(stage, cache, prim, skinning, conv, fps, limits, sample_times, path, warnings):
    """One skeleton's (skeleton, motion, mesh, skin, asset meta, clip meta, clip name); :class:`_Skip` if unusable."""
    name = str(prim.GetPath())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(prim))
    if not query:
        raise _Skip(
            "invalid_skeleton",
            f"UsdSkel rejects skeleton {name} (see its diagnostics: joints must name parents before children)",
        )
    tokens = [str(t) for t in query.GetJointOrder()]
    if not tokens:
        raise _Skip("empty_skeleton", f"skeleton {name} has no joints")
    limits.check("joints", len(tokens), path, f"skeleton {name}")
    order, parents, synthetic = parents_first(np.asarray(query.GetTopology().GetParentIndices(), np.int64), path, name)
    anim = query.GetAnimQuery()
    start, end = _time_range(stage, anim)
    tcps = float(stage.GetTimeCodesPerSecond())
    if not (np.isfinite(tcps) and tcps > 0):
        raise IngestError("bad_fps", f"timeCodesPerSecond is {tcps}", path)
    if (end - start) / tcps > limits.max_duration_s:
        raise IngestError("too_large", f"{(end - start) / tcps:.1f} s exceeds {limits.max_duration_s} s", path)
    if not anim:
        warnings.append(f"skeleton {name} has no SkelAnimation: a single-frame rest clip")
        secs = np.zeros(1)
    else:
        secs = sample_grid(0.0, (end - start) / tcps, fps, sample_times, limits, path, joints=len(tokens))
    if anim and list(anim.GetBlendShapeOrder()):
        warnings.append(f"skeleton {name}: blend shape weights in its animation are ignored")

    xform = UsdGeom.Xformable(prim)
    t0 = Usd.TimeCode(start)
    place0 = conv @ _columns(xform.ComputeLocalToWorldTransform(t0))
    bind = UsdSkel.Skeleton(prim).GetBindTransformsAttr().Get()
    if bind is None or len(bind) != len(tokens):
        bind = query.ComputeJointSkelTransforms(t0, True)
        if not bind or len(bind) != len(tokens):
            raise _Skip("invalid_skeleton", f"skeleton {name} has neither bindTransforms nor restTransforms")
        warnings.append(f"skeleton {name} has no valid bindTransforms; the rest pose (restTransforms) is used")
    rest_g = place0 @ _columns(bind)  # (J, 4, 4)
    if _not_rigid(rest_g):
        warnings.append(
            f"skeleton {name}: bind transforms carry non-uniform scale, shear or a mirror; rest "
            "frames keep rotation and translation only, so skinning may differ from UsdSkel"
        )
    posed = np.empty((len(secs), len(tokens), 4, 4))
    places = np.empty((len(secs), 4, 4))
    for f, s in enumerate(secs):
        t = Usd.TimeCode(float(start + s * tcps))
        joint = query.ComputeJointSkelTransforms(t)
        if (not joint or len(joint) != len(tokens)) and not anim:
            if f == 0:
                warnings.append(f"skeleton {name} has no restTransforms: its rest clip holds the bind pose")
            joint = bind
        if not joint or len(joint) != len(tokens):
            raise IngestError(
                "bad_animation",
                f"skeleton {name}: joint transforms could not be computed at time code {t.GetValue()}",
                path,
            )
        places[f] = conv @ _columns(xform.ComputeLocalToWorldTransform(t))
        posed[f] = places[f] @ _columns(joint)

    # Parents-first order; the synthetic root is the skeleton prim's own frame.
    old = np.maximum(order, 0)
    rest_g = rest_g[old]
    posed = posed[:, old]
    if synthetic:
        rest_g[0] = place0
        posed[:, 0] = places
    rest_rot, rest_pos = rest_from_matrices(rest_g)
    names = tuple(SYNTHETIC_ROOT if o < 0 else tokens[o] for o in order)
    skel = Skeleton(parents, rest_rot, rest_pos, names)
    r, o = kinematics.inverse_matrices(skel.parents, skel.rest_rotations, skel.rest_positions, posed)
    motion = Motion(fps, quat.canonical(r), o)

    mesh = skin = None
    ameta = {"usd_skeleton": name, "synthetic_root": synthetic}
    surface = skinned_surface(skinning, tokens, t0, limits, path, warnings)
    if surface is None:
        warnings.append(f"skeleton {name} has no skinned polygon mesh: skeleton only")
    else:
        new_of_old = np.empty(len(tokens), np.int64)
        new_of_old[order[order >= 0]] = np.nonzero(order >= 0)[0]
        pts = surface.points @ place0[:3, :3].T + place0[:3, 3]
        mesh = Mesh(pts, surface.faces, surface.uvs)
        skin = Skin(new_of_old[surface.joints], surface.weights, len(parents))
        method = surface.methods[0] if len(surface.methods) == 1 else surface.methods
        ameta.update(skinning_method=method, mesh_prims=surface.prims)
        if "dualQuaternion" in surface.methods:
            warnings.append(
                f"skeleton {name}: dual-quaternion skinning; linear blend skinning of this asset "
                "will not reproduce it exactly"
            )
        if surface.blend_shapes:
            warnings.append(f"skeleton {name}: blend shapes are not part of the representation; ignored")
    cmeta = {
        "usd_skeleton": name,
        "usd_animation": str(anim.GetPrim().GetPath()) if anim else None,
        "start_time_code": start,
        "end_time_code": end,
        "time_codes_per_second": tcps,
    }
    clip_name = anim.GetPrim().GetName() if anim else "rest"
    return skel, motion, mesh, skin, ameta, cmeta, clip_name

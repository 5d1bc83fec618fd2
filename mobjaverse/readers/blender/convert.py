"""Main-process side of the Blender path: a worker's ``.npz`` -> :class:`ReadResult` in docs/conventions.md.

Blender is Z up; ours is Y up, so every world quantity is rotated by ``C``, the map
``(x, y, z)_blender -> (x, z, -y)_ours`` (a proper rotation, -90 degrees about X). Positions become
``C p`` and global orientations ``C m``; a bone's own axes are kept, so local rotations and offsets are
unchanged by the map. Object and armature scale is applied to positions (so metres come out right) and
dropped from orientations.

Motion: the worker samples, per frame, the evaluated world matrix of every joint
(``armature.matrix_world @ pose_bone.matrix``). We take ``(m*, p*)`` from it and recover ``(r, o)`` with the
analytic IK of docs/conventions.md. For a bone without constraints under a uniformly scaled armature
this *is* Blender's ``matrix_basis`` (``r`` its rotation, ``o`` its translation times the armature's
scale; ``tests/readers/test_blender.py`` checks it); where constraints, IK or drivers move a bone, the
evaluated pose is what the mesh shows, so it is the one we keep.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import kinematics, quat
from ...data import Asset, Clip, InvalidData, Mesh, Motion, Provenance, ReadResult, Skeleton, Skin, TextureRef
from ...quat import Z_UP_TO_Y_UP
from ..base import DEFAULT_LIMITS, IngestError, Limits, asset_id, clip_id, safe_join
from ..blend_file import escaping_libraries
from .clip_rules import gltf_clip_groups, gltf_joint_names
from .conventions import Convention, bvh_convention, gltf_convention
from .keys import slerp_between_keys

#: Blender world -> ours: (x, y, z) -> (x, z, -y).
AXES = Z_UP_TO_Y_UP
AXES_Q = quat.from_matrix(AXES)

#: Formats whose LINEAR rotations are slerped between keys (glTF by its spec, BVH as the native reader does).
SLERP_FORMATS = ("gltf", "glb", "bvh")

#: A relative scale change larger than this between rest and a posed frame is reported as dropped scale.
SCALE_TOLERANCE = 1e-4
#: Beyond this (radians, or fraction of the skeleton's extent) the evaluated pose is not the pose basis.
BASIS_TOLERANCE = 1e-4


def to_ours(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blender world 4x4 matrices ``(..., 4, 4)`` -> positions ``(..., 3)``, orientations ``(..., 4)``, scale."""
    t, q, s = quat.decompose_matrix(mats)
    return t @ AXES.T, quat.normalize(quat.mul(AXES_Q, q)), s


def basis_deviation(
    basis: np.ndarray, r: np.ndarray, o: np.ndarray, rest_scale: np.ndarray, first: int, extent: float
) -> tuple[float, float]:
    """How far ``(r, o)`` is from Blender's pose-bone ``matrix_basis`` ``(T, J, 4, 4)``.

    The direct map is ``r = rotation(basis)`` and ``o = armature scale * translation(basis)``. Returns the
    largest rotation difference (radians) and offset difference (as a fraction of the skeleton's extent)
    over joints ``first:`` (a virtual root has no basis).
    """
    bt, bq, _ = quat.decompose_matrix(basis[:, first:])
    rot = float(quat.angle_between(r[:, first:], bq).max()) if bt.size else 0.0
    off = float(np.abs(o[:, first:] - rest_scale[first:] * bt).max()) / extent if bt.size else 0.0
    return rot, off


def load_output(npz_path: str | os.PathLike) -> tuple[dict, dict]:
    """Open a worker's output with pickling off and check it holds what its meta promises."""
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except Exception as e:  # noqa: BLE001  anything unreadable is the worker's fault, not ours
        raise IngestError("bad_worker_output", f"unreadable worker output: {type(e).__name__}: {e}") from e
    rigs = meta.get("rigs")
    if not isinstance(rigs, list):
        raise IngestError("bad_worker_output", "worker output has no rig list")
    for k, rig in enumerate(rigs):
        need = [f"rig{k}_rest", f"rig{k}_parents"] + [f"rig{k}_clip{c}_world" for c in range(len(rig["clips"]))]
        missing = [n for n in need if n not in arrays]
        if missing:
            raise IngestError("bad_worker_output", f"worker output lacks {missing}")
    return arrays, meta


def _texture(tex: dict, arrays: dict, key: str, source: Path, warnings: list[str]) -> TextureRef | None:
    if tex.get("packed"):
        return TextureRef(data=arrays[key].tobytes(), mime=tex.get("mime"), name=tex.get("name"))
    fp = tex.get("filepath")
    if not fp:
        warnings.append(f"texture {tex.get('name')!r} has neither a file nor packed data")
        return None
    base = source.parent.resolve()
    rel = fp[2:] if fp.startswith("//") else fp  # Blender's "relative to the .blend" prefix
    if os.path.isabs(rel):
        target = Path(rel).resolve()
        if target != base and base not in target.parents:
            warnings.append(f"texture {tex.get('name')!r} points outside the asset's folder; not recorded")
            return None
        rel = str(target.relative_to(base))
    try:
        target = safe_join(base, rel.replace("\\", "/"), source)
    except IngestError:
        warnings.append(f"texture {tex.get('name')!r} points outside the asset's folder; not recorded")
        return None
    return TextureRef(uri=str(target.relative_to(base)), mime=tex.get("mime"), name=tex.get("name"))


def _rig_mesh(k: int, rig: dict, arrays: dict, j_count: int, source: Path, warnings: list[str], conv=None):
    if f"rig{k}_vertices" not in arrays:
        return None, None
    joints = arrays[f"rig{k}_skin_joints"]
    if conv is not None:
        joints = conv.old_to_new()[joints].astype(joints.dtype)
    verts = arrays[f"rig{k}_vertices"] @ AXES.T
    textures = [_texture(t, arrays, f"rig{k}_tex{i}", source, warnings) for i, t in enumerate(rig["textures"])]
    mesh = Mesh(verts, arrays[f"rig{k}_faces"], arrays.get(f"rig{k}_uvs"), tuple(t for t in textures if t))
    skin = Skin(joints, arrays[f"rig{k}_skin_weights"], j_count)
    return mesh, skin


def _bvh(source: Path, limits: Limits):
    """The file as the native BVH reader parses it, and its unit rule (Blender's importer keeps file units)."""
    from ..bvh import UNIT_SCALES, detect_units, parse_bvh

    bvh = parse_bvh(source, limits)
    rest = np.zeros((len(bvh.joints), 3))
    for k, jt in enumerate(bvh.joints):
        rest[k] = jt.offset + (rest[jt.parent] if jt.parent >= 0 else 0)
    unit, _ = detect_units(bvh.joints, rest, "y")
    return bvh, (unit, UNIT_SCALES[unit])


@dataclass
class _Rig:
    """One rig in Blender's convention (``parents``, ``rest_*``, old joint order) and the written skeleton."""

    k: int
    info: dict
    parents: np.ndarray
    rest_q: np.ndarray
    rest_p: np.ndarray  # scaled to metres
    rest_s: np.ndarray
    skeleton: Skeleton  # in the native convention when ``conv`` is set
    conv: Convention | None
    unit_scale: float
    units: str | None


def _convention(fmt: str, source: Path, rig: dict, names, parents, rest_q, bvh, unit_scale) -> Convention | None:
    if fmt in ("gltf", "glb"):
        return gltf_convention(source, names, parents, rig["kind"], rig["virtual_root"])
    if fmt == "bvh" and bvh is not None:
        from ..bvh import _unique_names

        return bvh_convention(bvh, _unique_names([jt.name for jt in bvh.joints]), names, parents, rest_q, unit_scale)
    return None


def _to_native(rc: _Rig, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (p, q) if rc.conv is None else rc.conv.apply(p, q)


def _take(
    rc: _Rig,
    c: int,
    info: dict,
    arrays: dict,
    src_fps: float,
    fps: float,
    fmt: str,
    limits: Limits,
    source,
    warnings: list[str],
):
    """One take's motion and meta; rotations on LINEAR segments slerped where the format says so."""
    k, rig, u = rc.k, rc.info, rc.unit_scale
    world = arrays[f"rig{k}_clip{c}_world"]
    if len(world) > limits.max_frames:
        raise IngestError("too_large", f"{len(world)} frames exceeds {limits.max_frames}", source)
    gp, gq, gs = to_ours(world)
    if np.abs(gs / np.maximum(rc.rest_s, 1e-12) - 1).max() > SCALE_TOLERANCE:
        warnings.append(f"{rig['name']}/{info['name']}: animated scale dropped")
    clip_meta = {
        "source_frame_start": info["frame_start"],
        "source_frame_end": info["frame_end"],
        "start_time_s": info["frame_start"] / src_fps,
        "action": info["action"],
        "rig_kind": rig["kind"],
        "source_fps": src_fps,
    }
    if info.get("nla_strip"):
        clip_meta["nla_strip"] = info["nla_strip"]
    if rc.units is not None:
        clip_meta.update(units=rc.units, unit_scale=u, units_auto=True)
    basis = arrays.get(f"rig{k}_clip{c}_basis")
    if basis is not None:  # checked in Blender's own convention, where r is the pose basis
        r, o = kinematics.inverse(rc.parents, rc.rest_q, rc.rest_p, gq, gp * u)
        extent = rc.skeleton.extent() / u
        nb = int(rig.get("num_bone_joints", len(rc.parents)))  # props under the armature have no pose basis
        dev = basis_deviation(
            basis[:, :nb], r[:, :nb], o[:, :nb] / u, rc.rest_s[:nb], int(rig["virtual_root"]), extent
        )
        clip_meta.update(basis_rotation_dev_rad=dev[0], basis_offset_dev=dev[1])
        if dev[0] > BASIS_TOLERANCE or dev[1] > BASIS_TOLERANCE:
            warnings.append(
                f"{rig['name']}/{info['name']}: evaluated pose differs from matrix_basis (constraints, IK, "
                f"non-inherited transforms or the armature object's own animation); the evaluated pose is kept"
            )
    s = rc.skeleton
    gp, gq = _to_native(rc, gp * u, gq)
    r, o = kinematics.inverse(s.parents, s.rest_rotations, s.rest_positions, gq, gp)
    key_frames = arrays.get(f"rig{k}_clip{c}_key_frames")
    if fmt in SLERP_FORMATS and key_frames is not None and len(key_frames):
        kp, kq, _ = to_ours(arrays[f"rig{k}_clip{c}_key_world"])
        kp, kq = _to_native(rc, kp * u, kq)
        key_r, _ = kinematics.inverse(s.parents, s.rest_rotations, s.rest_positions, kq, kp)
        mask = arrays[f"rig{k}_clip{c}_key_mask"]
        if rc.conv is not None:
            mask = np.where(rc.conv.perm[None, :] >= 0, mask[:, np.maximum(rc.conv.perm, 0)], 0)
        clip_meta["slerped_samples"] = slerp_between_keys(r, arrays[f"rig{k}_clip{c}_frames"], key_r, key_frames, mask)
    animated = set(info.get("animated", []))
    if rc.conv is not None:
        new = rc.conv.old_to_new()
        animated = {int(new[j]) for j in animated if j < len(new) and new[j] >= 0}
    return info["name"], Motion(fps, quat.normalize(r), o), clip_meta, animated


def _group(source: Path, fmt: str, takes: list) -> list[tuple[str, Motion, dict]]:
    """Takes -> clips: for glTF the native reader's grouping, names and order; otherwise one clip per take."""
    groups = gltf_clip_groups(source, [t[0] for t in takes]) if fmt in ("gltf", "glb") and takes else None
    if groups is None:
        return [(name, motion, meta) for name, motion, meta, _ in takes]
    out = []
    for name, members in groups:
        first = takes[members[0]]
        motion, meta = first[1], dict(first[2])
        if len(members) > 1 and all(takes[m][1].num_frames == motion.num_frames for m in members):
            r, o = motion.rotations.copy(), motion.offsets.copy()
            claimed = set(first[3])
            for m in members[1:]:
                joints = sorted(takes[m][3] - claimed)  # each joint from the first take that animates it
                claimed |= takes[m][3]
                r[:, joints] = takes[m][1].rotations[:, joints]
                o[:, joints] = takes[m][1].offsets[:, joints]
            motion = Motion(motion.fps, r, o)
            meta["merged_takes"] = [takes[m][0] for m in members]
            meta["action"] = ",".join(takes[m][2]["action"] for m in members)
        elif len(members) > 1:
            out.extend((takes[m][0], takes[m][1], takes[m][2]) for m in members)
            continue
        meta["source_take"] = first[0]
        out.append((name, motion, meta))
    return out


def convert(
    arrays: dict, meta: dict, source: str | os.PathLike, sha256: str, fps: float, limits: Limits = DEFAULT_LIMITS
) -> ReadResult:
    """Build assets and clips from a worker's arrays and meta (see ``worker.py`` for the layout).

    Raises:
        IngestError: ``no_animation`` when no rig has a clip or a skinned mesh; ``too_large`` past ``limits``;
            the data model's reason for anything that breaks an invariant.
    """
    source = Path(source)
    fmt = source.suffix.lower().lstrip(".")
    escaping = escaping_libraries(meta.get("libraries") or [], source.parent)
    if escaping:  # Blender linked them in (the check before load missed them); none of their data may reach a table
        raise IngestError("uri_escape", f"the file links libraries outside its folder: {escaping}", source)
    warnings = list(meta.get("warnings", []))
    result = ReadResult(warnings=warnings)
    rigs = meta["rigs"]
    src_fps = float(meta["scene_fps"])
    prov = Provenance(str(source), sha256, fmt, source_fps=src_fps)
    # BVH: the native reader's parse, for its unit rule and skeleton convention
    bvh, (units, unit_scale) = _bvh(source, limits) if fmt == "bvh" else (None, (None, 1.0))
    try:
        for k, rig in enumerate(rigs):
            warnings.extend(rig.get("warnings", []))
            parents = arrays[f"rig{k}_parents"]
            if len(parents) > limits.max_joints:
                raise IngestError(
                    "too_large", f"{len(parents)} joints exceeds the limit of {limits.max_joints}", source
                )
            rest_p, rest_q, rest_s = to_ours(arrays[f"rig{k}_rest"])
            names = tuple(rig["joint_names"])
            if fmt in ("gltf", "glb"):
                names = gltf_joint_names(source, names)
            conv = _convention(fmt, source, rig, names, parents, rest_q, bvh, unit_scale)
            if conv is None:
                skeleton = Skeleton(parents, rest_q, rest_p * unit_scale, names)
            else:
                p_native, q_native = conv.apply(rest_p * unit_scale, rest_q)
                skeleton = Skeleton(conv.parents, quat.normalize(q_native), p_native, conv.names)
            mesh, skin = _rig_mesh(k, rig, arrays, skeleton.num_joints, source, warnings, conv)
            aid = asset_id(sha256, k, len(rigs))
            n_before = len(result.clips)
            asset_meta = {
                "rig_kind": rig["kind"],
                "rig_name": rig["name"],
                "virtual_root": rig["virtual_root"],
                "blender": meta.get("blender"),
                "mesh_objects": rig.get("mesh_objects", []),
            }
            if mesh is not None and mesh.uvs is not None:
                asset_meta["uv_origin"] = "bottom_left"  # Blender's, whatever the source format (a glTF's too)
            result.assets.append(Asset(aid, skeleton, prov, mesh, skin, asset_meta))
            weight = None if skin is None else skin.joint_weight
            rc = _Rig(k, rig, parents, rest_q, rest_p * unit_scale, rest_s, skeleton, conv, unit_scale, units)
            takes = [
                _take(rc, c, info, arrays, src_fps, fps, fmt, limits, source, warnings)
                for c, info in enumerate(rig["clips"])
            ]
            for name, motion, clip_meta in _group(source, fmt, takes):
                result.clips.append(
                    Clip(
                        clip_id(aid, len(result.clips) - n_before),
                        aid,
                        name,
                        skeleton,
                        motion,
                        prov,
                        weight,
                        clip_meta,
                    )
                )
    except InvalidData as e:
        raise IngestError(e.reason, e.message, source) from e
    if not result.clips:
        if not any(a.skin is not None for a in result.assets):
            names = ", ".join(f"{r['name']} ({len(r['joint_names'])} joints)" for r in rigs)
            raise IngestError(
                "no_animation",
                f"no action, NLA track or animated object, and no skinned mesh: a bare skeleton ({names})",
                source,
            )
        warnings.append("rigged and skinned but not animated: assets only, no clips")
    return result

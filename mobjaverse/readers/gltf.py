"""glTF 2.0 / GLB reader: every skin an asset, every animation a clip, resampled to the target fps.

glTF is already Y up and in metres, so no axis or unit change is needed. For each skin:

* the skeleton is the skin's joints, each parented to its nearest joint ancestor; a forest is rooted at the
  nearest common ancestor node (or a synthetic identity root), and joints are sorted parent-first;
* the rest pose is the bind pose, ``C · IBM⁻¹`` per joint, where ``C = W_r · IBM_r`` for the first skin joint
  ``r`` maps the skin's bind space into the scene (identity for the usual exporters, the mesh node's transform
  for some); without inverse bind matrices it is the default node pose. Scale is dropped from rotations;
* motion: each animation is sampled at the target fps over its key-time range (or at explicit
  ``sample_times``), the joints' world matrices are evaluated through the whole node graph (non-joint
  ancestors included), and local rotations and elastic offsets come from the analytic IK, so the reference
  FK reproduces the joints' world positions exactly;
* the mesh merges every primitive of every node bound to the skin, in the same model space as the rest pose.

A file with animations but no skin (an articulated object) gives one asset whose skeleton is the scene's
node tree and zero skin weights. A file with a skin and no animation gives a single-frame rest clip.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .. import kinematics
from ..data import Asset, Clip, Motion, Provenance, ReadResult, Skeleton
from .base import (
    DEFAULT_LIMITS,
    IngestError,
    Limits,
    asset_id,
    check_file,
    clip_id,
    read_guarded,
    sample_grid,
    sha256_file,
)
from .gltf_anim import Animation, group_animations, load_animations, local_matrices
from .gltf_io import Document, index, load_document
from .gltf_mesh import skin_surface
from .gltf_scene import build_hierarchy, scene_members
from .scene import Hierarchy, Rig, make_rig, rest_from_matrices, rig_world

log = logging.getLogger(__name__)


def _skin_rig(doc: Document, h: Hierarchy, k: int) -> tuple[Rig, np.ndarray, np.ndarray, np.ndarray]:
    """Rig, rest global matrices ``(J, 4, 4)``, skin-joint -> skeleton-joint map and bind-to-model matrix."""
    skin = doc.items("skins")[k]
    joints = [index(j, len(h.parents), f"skin {k} joint", doc.path) for j in skin.get("joints") or []]
    if not joints:
        raise IngestError("bad_skin", f"skin {k} has no joints", doc.path)
    doc.limits.check("joints", len(joints), doc.path, f"skin {k}")
    rig = make_rig(h, joints, doc.path)
    pos = rig.joint_of()
    joint_map = np.array([pos[n] for n in joints], dtype=np.int64)
    rest = rig_world(h, rig, None, None)
    to_model = np.eye(4)
    if skin.get("inverseBindMatrices") is not None:
        ibm = doc.accessor(skin["inverseBindMatrices"])
        if ibm.shape != (len(joints), 16):
            raise IngestError(
                "bad_skin", f"skin {k}: {ibm.shape[0]} inverse bind matrices for {len(joints)} joints", doc.path
            )
        if not np.all(np.isfinite(ibm)):
            raise IngestError("non_finite", f"skin {k}: inverse bind matrices hold NaN or infinite values", doc.path)
        ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
        det = np.linalg.det(ibm[:, :3, :3])
        if np.any(np.abs(det) < 1e-12):
            raise IngestError("bad_skin", f"skin {k}: a singular inverse bind matrix", doc.path)
        first = 1 if rig.added_root else 0
        r = joints.index(rig.nodes[first])
        to_model = rest[first] @ ibm[r]
        rest[joint_map] = to_model @ np.linalg.inv(ibm)
    return rig, rest, joint_map, to_model


def _times(group: list[Animation], fps: float, sample_times, doc: Document, nodes: int) -> np.ndarray:
    start, end = min(a.start for a in group), max(a.end for a in group)
    return sample_grid(start, end, fps, sample_times, doc.limits, doc.path, joints=nodes)


def _motion(h: Hierarchy, rig: Rig, skeleton: Skeleton, channels, ts: np.ndarray, fps: float) -> Motion:
    """Local rotations and elastic offsets whose FK gives the joints' world transforms at times ``ts``."""
    world = rig_world(h, rig, local_matrices(h, channels, ts), len(ts))  # (T, J, 4, 4)
    s = skeleton
    return Motion(fps, *kinematics.inverse_matrices(s.parents, s.rest_rotations, s.rest_positions, world))


def _clips(
    doc: Document,
    h: Hierarchy,
    rig: Rig,
    skeleton: Skeleton,
    groups: list[list[Animation]],
    fps: float,
    sample_times,
    aid: str,
    prov: Provenance,
    weight: np.ndarray,
) -> list[Clip]:
    relevant = set(h.closure(rig.nodes))
    clips = []
    for group in groups:
        channels = [c for a in group for c in a.channels if c.node in relevant]
        if not channels:
            continue
        ts = _times(group, fps, sample_times, doc, len(relevant))
        motion = _motion(h, rig, skeleton, channels, ts, fps)
        names = [a.name for a in group if a.name]
        name = names[0] if names else f"animation_{group[0].index}"
        meta = {
            "animations": [a.index for a in group],
            "joint_nodes": list(rig.nodes),
            "source_time_range": [min(a.start for a in group), max(a.end for a in group)],
        }
        if sample_times is not None:
            meta["sample_times"] = [float(t) for t in ts]
        clips.append(Clip(clip_id(aid, len(clips)), aid, name, skeleton, motion, prov, weight, meta))
    return clips


def _read(path: Path, fps: float, limits: Limits, sample_times) -> ReadResult:
    check_file(path, limits)
    sha = sha256_file(path)
    doc = load_document(path, limits)
    h = build_hierarchy(doc)
    anims = load_animations(doc, h)
    groups = group_animations(anims)
    prov = Provenance(str(path), sha, "glb" if doc.is_glb else "gltf", None, None)
    skins = doc.items("skins")
    result = ReadResult()
    if not skins:
        if not anims:
            raise IngestError("no_skeleton", "the file has neither a skin nor an animation", path)
        members = sorted(scene_members(doc, h))  # node order, which writers usually make parent-first
        limits.check("joints", len(members), path, "scene nodes")
        rig = make_rig(h, members, path)
        rest_m, rest_p = rest_from_matrices(rig_world(h, rig, None, None))
        skel = Skeleton(rig.parents, rest_m, rest_p, rig.names)
        aid = asset_id(sha, 0, 1)
        result.assets.append(Asset(aid, skel, prov, meta={"joint_nodes": list(rig.nodes), "skin": None}))
        result.clips += _clips(doc, h, rig, skel, groups, fps, sample_times, aid, prov, None)
        return result
    for k in range(len(skins)):
        rig, rest, joint_map, to_model = _skin_rig(doc, h, k)
        rest_m, rest_p = rest_from_matrices(rest)
        skel = Skeleton(rig.parents, rest_m, rest_p, rig.names)
        mesh, skin, warns = skin_surface(doc, k, joint_map, len(rig.nodes), to_model)
        result.warnings += [f"skin {k}: {w}" for w in warns]
        aid = asset_id(sha, k, len(skins))
        asset = Asset(aid, skel, prov, mesh, skin, {"joint_nodes": list(rig.nodes), "skin": k})
        result.assets.append(asset)
        clips = _clips(doc, h, rig, skel, groups, fps, sample_times, aid, prov, asset.joint_skin_weight)
        if not clips:
            result.warnings.append(f"skin {k}: no animation moves it; one frame of the default node pose written")
            meta = {"animations": [], "joint_nodes": list(rig.nodes), "rest_pose": True}
            motion = _motion(h, rig, skel, [], np.zeros(1), fps)
            clips = [Clip(clip_id(aid, 0), aid, "rest", skel, motion, prov, asset.joint_skin_weight, meta)]
        result.clips += clips
    return result


def read_gltf(path: Path, *, fps: float = 30.0, limits: Limits = DEFAULT_LIMITS, sample_times=None) -> ReadResult:
    """Read a ``.gltf`` or ``.glb`` file.

    Args:
        path: the file; external buffers and images must lie in its folder.
        fps: target frame rate of the clips.
        limits: caps on untrusted input.
        sample_times: explicit sample times in seconds ``(T,)`` used for every clip instead of the fps grid
            (tests sample at the source's key times this way); the clips' ``fps`` stays ``fps``.

    Returns:
        One asset per skin (or one for the node tree of an unskinned animated file) and one clip per animation.

    Raises:
        IngestError: with a reason code (``parse_error``, ``truncated``, ``buffer_overrun``, ``uri_escape``,
            ``cyclic_hierarchy``, ``multiple_parents``, ``non_finite``, ``no_skeleton``, ``bad_skin``, ...).
    """
    path = Path(path)
    return read_guarded(path, "glTF", _read, path, fps, limits, sample_times, sample_times=sample_times)

"""Collada 1.4 / 1.5 (``.dae``) reader in pure Python: every skin instance an asset, the animation as clips.

Blender 5 dropped its Collada importer, so ``.dae`` files are read here. The XML is parsed with
``xml.etree`` after refusing any DOCTYPE (no entities, so no expansion bombs or external entities); see
:mod:`.collada_xml`. Everything is converted to our frame (Y up, metres) from ``asset/up_axis`` and
``asset/unit``. For each ``<instance_controller>`` of a ``<skin>``:

* the skeleton is the skin's joints (its Name_array names matched to node sids under the instance's
  ``<skeleton>`` roots, then anywhere; IDREF_array names are node ids) plus every JOINT node under those
  roots (control and IK bones that deform nothing), each parented to its nearest member ancestor; a forest is
  rooted at the nearest common ancestor node (or a synthetic identity root), members sorted parent-first;
* rest frames are the bind pose ``IBM⁻¹`` for skinned joints and the scene's default pose for the others;
  the mesh is ``bind_shape_matrix · positions``, so our LBS reproduces Collada skinning (:mod:`.collada_skin`);
* motion: each clip (one per ``<animation_clip>``, else all animations together) is sampled at the target
  fps over its time range (or at ``sample_times``), world matrices are evaluated through the whole node
  tree, and the analytic IK gives local rotations and elastic offsets, so FK reproduces the world positions.

A file with animated nodes and no skin gives one asset whose skeleton is the whole scene node tree (no
mesh, zero skin weights), as the glTF reader does. A skin without animation gets a one-frame rest clip.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .. import kinematics
from ..data import Asset, Clip, Mesh, Motion, Provenance, ReadResult, Skeleton, Skin, TextureRef
from .base import (
    DEFAULT_LIMITS,
    IngestError,
    Limits,
    asset_id,
    check_file,
    clip_id,
    read_guarded,
    safe_join,
    sample_grid,
    sha256_file,
)
from .collada_anim import AnimationClip, animated_locals, load_clips
from .collada_scene import Node, convert_local, hierarchy, local_matrix, scene_nodes
from .collada_skin import read_skin
from .collada_xml import Document, convert_frames, convert_points, load_document
from .scene import SYNTHETIC, Hierarchy, Rig, make_rig, rest_from_matrices, rig_world

log = logging.getLogger(__name__)


def _world(doc: Document, h: Hierarchy, nodes: list[Node], rig: Rig, clip: AnimationClip | None, ts):
    """``(J, 4, 4)`` default or ``(T, J, 4, 4)`` animated world matrices of the rig's nodes, our coordinates."""
    animated = None
    if clip is not None:
        animated = {
            n: convert_local(doc, local_matrix(nodes[n].ops, len(ts), ops), nodes[n].parent < 0)
            for n, ops in animated_locals(nodes, clip.channels, ts).items()
        }
    return rig_world(h, rig, animated, None if ts is None else len(ts))


def _subtree(nodes: list[Node], root: int) -> list[int]:
    out, i = [root], root + 1
    inside = {root}
    while i < len(nodes) and nodes[i].parent in inside:  # preorder: a subtree is a contiguous run
        inside.add(i)
        out.append(i)
        i += 1
    return out


def _first(nodes: list[Node], indices, key: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for i in indices:
        v = getattr(nodes[i], key)
        if v:
            out.setdefault(v, i)
    return out


def _resolve_joints(doc: Document, nodes: list[Node], names: list[str], by_idref: bool, roots: list[int]):
    """Node index of each skin joint name: an id (IDREF_array), else a sid under the skeleton roots, else anywhere."""
    every = range(len(nodes))
    if by_idref:
        tables = [_first(nodes, every, "id")]
    else:
        scoped = [i for r in roots for i in _subtree(nodes, r)]
        tables = [_first(nodes, scoped, "sid")] + [_first(nodes, every, k) for k in ("sid", "id", "name")]
    out = []
    for name in names:
        hit = next((t[name] for t in tables if name in t), None)
        if hit is None:
            raise IngestError("bad_reference", f"skin joint {name!r} names no node of the scene", doc.path)
        out.append(hit)
    return out


def _skin_instances(doc: Document, nodes: list[Node]) -> list[tuple[object, list[int]]]:
    """``(controller element, skeleton root nodes)`` of every distinct skin instance in the scene."""
    by_id = {}
    for i, n in enumerate(nodes):
        if n.id:
            by_id.setdefault(n.id, i)
    seen, out = set(), []
    for n in nodes:
        for url, skels in n.controllers:
            ctrl = doc.ref(url, f"node {n.name!r} instance_controller", "controller")
            if ctrl.find("skin") is None:
                doc.warnings.append(f"controller {url!r} is not a skin (morph only); ignored")
                continue
            roots = []
            for s in skels:
                if not s.startswith("#") or s[1:] not in by_id:
                    raise IngestError("bad_reference", f"instance_controller skeleton {s!r} names no node", doc.path)
                roots.append(by_id[s[1:]])
            key = (id(ctrl), tuple(roots))
            if key not in seen:
                seen.add(key)
                out.append((ctrl, roots))
    if not out:  # skins nobody instantiates: their joints are still in the scene
        out = [(c, []) for c in doc.root.findall("library_controllers/controller") if c.find("skin") is not None]
    return out


def _times(clip: AnimationClip, fps: float, sample_times, doc: Document, nodes: int) -> np.ndarray:
    start, end = clip.key_range()
    return sample_grid(start, end, fps, sample_times, doc.limits, doc.path, joints=nodes)


def _textures(doc: Document) -> tuple[TextureRef, ...]:
    out = []
    for im in doc.root.iter("image"):
        el = im.find("init_from")
        uri = (
            el.findtext("ref")
            if el is not None and el.find("ref") is not None
            else el.text
            if el is not None
            else None
        )
        if uri and uri.strip():
            uri = uri.strip()
            safe_join(doc.folder, uri, doc.path)  # checked, never opened
            out.append(TextureRef(uri=uri, name=im.get("name") or im.get("id")))
    return tuple(out)


class _Scene:
    """What every asset of one file shares."""

    def __init__(self, path: Path, fps: float, limits: Limits, sample_times):
        check_file(path, limits)
        self.sha = sha256_file(path)
        self.doc = load_document(path, path.read_bytes(), limits)
        self.nodes = scene_nodes(self.doc)
        self.h = hierarchy(self.doc, self.nodes)
        self.clips = load_clips(self.doc, self.nodes)
        self.fps, self.sample_times = fps, sample_times
        self.prov = Provenance(str(path), self.sha, "dae", None, None)

    def joint_ids(self, rig: Rig) -> list[str | None]:
        return [None if n == SYNTHETIC else (self.nodes[n].id or self.nodes[n].name) for n in rig.nodes]

    def motion(self, rig: Rig, skel: Skeleton, clip: AnimationClip | None, ts: np.ndarray) -> Motion:
        world = _world(self.doc, self.h, self.nodes, rig, clip, ts)
        return Motion(
            self.fps, *kinematics.inverse_matrices(skel.parents, skel.rest_rotations, skel.rest_positions, world)
        )

    def clips_for(self, rig: Rig, skel: Skeleton, aid: str, weight) -> list[Clip]:
        relevant = set(self.h.closure(rig.nodes))
        out = []
        for clip in self.clips:
            if not any(set(c.nodes) & relevant for c in clip.channels):
                continue
            ts = _times(clip, self.fps, self.sample_times, self.doc, len(relevant))
            meta = {"joint_nodes": self.joint_ids(rig), "source_time_range": list(clip.key_range())}
            if self.sample_times is not None:
                meta["sample_times"] = [float(t) for t in ts]
            motion = self.motion(rig, skel, clip, ts)
            out.append(Clip(clip_id(aid, len(out)), aid, clip.name, skel, motion, self.prov, weight, meta))
        if not out:
            self.doc.warnings.append(f"asset {aid}: no animation moves it; one frame of the default node pose written")
            meta = {"joint_nodes": self.joint_ids(rig), "rest_pose": True}
            motion = self.motion(rig, skel, None, np.zeros(1))
            out = [Clip(clip_id(aid, 0), aid, "rest", skel, motion, self.prov, weight, meta)]
        return out


def _skin_asset(sc: _Scene, ctrl, roots: list[int], k: int, count: int, result: ReadResult) -> None:
    doc, nodes = sc.doc, sc.nodes
    sk = read_skin(doc, ctrl)
    joint_nodes = _resolve_joints(doc, nodes, sk.joint_names, sk.by_idref, roots)
    members = set(joint_nodes) | set(roots)
    members |= {i for r in roots for i in _subtree(nodes, r) if nodes[i].is_joint}
    members = sorted(members)  # preorder, so parents come first
    doc.limits.check("joints", len(members), doc.path)
    rig = make_rig(sc.h, members, doc.path)
    rest = _world(doc, sc.h, nodes, rig, None, None)
    pos = rig.joint_of()
    joint_map = np.array([pos[n] for n in joint_nodes], dtype=np.int64)
    rest[joint_map] = convert_frames(doc, np.linalg.inv(sk.ibm))
    rest_m, rest_p = rest_from_matrices(rest)
    skel = Skeleton(rig.parents, rest_m, rest_p, rig.names)
    g = sk.geometry
    bound = g.positions @ sk.bind_shape[:3, :3].T + sk.bind_shape[:3, 3]
    mesh = Mesh(convert_points(doc, bound), g.faces, g.uvs, _textures(doc))
    skin = Skin(joint_map[sk.joints], sk.weights, skel.num_joints)
    aid = asset_id(sc.sha, k, count)
    meta = {"joint_nodes": sc.joint_ids(rig), "skin": k, "controller": ctrl.get("id")}
    asset = Asset(aid, skel, sc.prov, mesh, skin, meta)
    result.assets.append(asset)
    result.clips += sc.clips_for(rig, skel, aid, asset.joint_skin_weight)


def _read(path: Path, fps: float, limits: Limits, sample_times) -> ReadResult:
    sc = _Scene(path, fps, limits, sample_times)
    result = ReadResult()
    skins = _skin_instances(sc.doc, sc.nodes)
    if skins:
        for k, (ctrl, roots) in enumerate(skins):
            _skin_asset(sc, ctrl, roots, k, len(skins), result)
    else:
        if not sc.clips:
            raise IngestError("no_skeleton", "the file has neither a skin nor an animation", path)
        members = list(range(len(sc.nodes)))
        limits.check("joints", len(members), path, "scene nodes")
        rig = make_rig(sc.h, members, path)
        rest_m, rest_p = rest_from_matrices(_world(sc.doc, sc.h, sc.nodes, rig, None, None))
        skel = Skeleton(rig.parents, rest_m, rest_p, rig.names)
        aid = asset_id(sc.sha, 0, 1)
        result.assets.append(Asset(aid, skel, sc.prov, meta={"joint_nodes": sc.joint_ids(rig), "skin": None}))
        result.clips += sc.clips_for(rig, skel, aid, None)
    result.warnings += sc.doc.warnings
    return result


def read_collada(path: Path, *, fps: float = 30.0, limits: Limits = DEFAULT_LIMITS, sample_times=None) -> ReadResult:
    """Read a Collada ``.dae`` file.

    Args:
        path: the file; images it names must lie in its folder (they are checked, not opened).
        fps: target frame rate of the clips.
        limits: caps on untrusted input.
        sample_times: explicit sample times in seconds ``(T,)`` used for every clip instead of the fps grid
            (tests sample at the source's key times this way); the clips' ``fps`` stays ``fps``.

    Returns:
        One asset per skin instance (or one for the node tree of an unskinned animated file), one clip per
        animation clip (all animations together when the file defines none).

    Raises:
        IngestError: with a reason code (``empty_file``, ``parse_error``, ``unsafe_xml``, ``cyclic_hierarchy``,
            ``no_skeleton``, ``non_finite``, ``bad_reference``, ``bad_skin``, ``bad_animation``, ``too_large``,
            ``uri_escape``, ...).
    """
    path = Path(path)
    errors = (np.linalg.LinAlgError,)
    return read_guarded(
        path, "Collada", _read, path, fps, limits, sample_times, sample_times=sample_times, extra_errors=errors
    )

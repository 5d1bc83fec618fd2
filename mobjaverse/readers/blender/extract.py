"""Blender-side extraction: runs inside the Blender environment (bpy + numpy only, never mobjaverse).

Everything here stays in Blender's own frame (Z up, Blender units times the objects' transforms); the
main process converts to docs/conventions.md (``convert.py``). What one asset yields is a list of *rigs*:

- an **armature rig** per armature object: joints are its bones (plus a virtual root at the armature
  object when it has several root bones); rest frames are ``matrix_world @ bone.matrix_local``; each
  clip stores, per frame, the evaluated world matrix of every joint (``matrix_world @ pose_bone.matrix``)
  and the pose-bone ``matrix_basis``; the skin comes from the vertex groups of meshes deformed by it;
  animated objects under it (props on bones) are joints too;
- an **object rig** for rigid hierarchies without an armature (``object_rig.py``).

Importing (with the add-on work-arounds of ``fbx_compat.py`` and ``gltf_compat.py``) and the armature rigs
live here; actions, takes and key tables in ``actions.py``.
"""

from __future__ import annotations

import os

import bpy
import numpy as np
from actions import (
    _owned_actions,
    _props,
    _restore,
    armature_takes,
    assign,
    channel_keys,
    frame_grid,
    key_table,
    play_on,
    play_strip,
    set_frame,
    stop_strip,
    strip_is_timed,
    strip_timing,
    take_strip,
)
from errors import ExtractError  # noqa: F401  (re-exported: the worker and mesh.py use extract.ExtractError)

#: file extension -> how Blender opens it
IMPORTERS = {
    ".fbx": "fbx",
    ".obj": "obj",
    ".glb": "gltf",
    ".gltf": "gltf",
    ".bvh": "bvh",
    ".blend": "blend",
    ".dae": "collada",
}

#: object types whose animation is not a character's motion (lights and cameras, common in asset packs)
NOT_MOTION = {"ARMATURE", "LIGHT", "CAMERA", "SPEAKER", "LIGHT_PROBE"}

MAX_INFLUENCES = 8
MAX_PACKED_BYTES = 64 << 20


def lock_down() -> None:
    """No Python from a file may run: auto-execution of scripts (and with it Python drivers) off."""
    prefs = bpy.context.preferences
    prefs.filepaths.use_scripts_auto_execute = False
    if hasattr(prefs.filepaths, "use_load_ui"):
        prefs.filepaths.use_load_ui = False


def reset_scene() -> None:
    """An empty scene with factory settings, so nothing of one asset leaks into the next."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    lock_down()


def open_asset(path: str, fps: float = 30.0) -> None:
    """Load ``path`` into the (empty) scene with the importer its extension selects (``fps``: the output rate)."""
    ext = "." + path.rsplit(".", 1)[-1].lower() if "." in path else ""
    kind = IMPORTERS.get(ext)
    if kind is None:
        raise ExtractError("unsupported_format", f"Blender reader has no importer for {ext or 'no extension'}")
    if kind == "collada":
        if not _collada_available():
            raise ExtractError(
                "unsupported_format",
                f"Collada (.dae) import was removed in Blender "
                f"{bpy.app.version_string}; convert the file to glTF or FBX first",
            )
        result = bpy.ops.wm.collada_import(filepath=path)
    elif kind == "blend":
        # use_scripts=False: registered text blocks and Python drivers are not run.
        result = bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
        lock_down()
    elif kind == "fbx":
        import fbx_compat

        fbx_compat.patch_fbx_importer()
        fbx_compat.patch_image_loading(os.path.dirname(os.path.abspath(path)))
        fbx_compat.patch_fbx_curves(fps)
        fbx_compat.patch_fbx_bone_props()
        # anim_offset=0: FBX time 0 is frame 0 (the default shifts the animation by one frame).
        result = bpy.ops.import_scene.fbx(filepath=path, anim_offset=0.0)
    elif kind == "gltf":
        import gltf_compat

        gltf_compat.patch_gltf_importer()
        result = bpy.ops.import_scene.gltf(filepath=path)
    elif kind == "obj":
        result = bpy.ops.wm.obj_import(filepath=path)
    else:
        # frame_start=0: the file's first frame is at time 0, as the native BVH reader counts it.
        result = bpy.ops.import_anim.bvh(
            filepath=path, frame_start=0, update_scene_fps=True, update_scene_duration=True
        )
    if "FINISHED" not in result:
        raise ExtractError("parse_error", f"Blender's {kind} importer returned {sorted(result)}")


def _collada_available() -> bool:
    """Blender 5.0 dropped the Collada importer; the operator's name still resolves but its type does not."""
    try:
        bpy.ops.wm.collada_import.get_rna_type()
        return True
    except (KeyError, AttributeError, RuntimeError):
        return False


def scene_fps() -> float:
    """The scene's frame rate; snapped to an integer within 1e-4 relative (BVH's ``Frame Time 0.0083333``
    makes Blender set 120 / 0.999996), as the native readers snap it."""
    r = bpy.context.scene.render
    fps = float(r.fps) / float(r.fps_base or 1.0)
    whole = round(fps)
    return float(whole) if whole > 0 and abs(fps - whole) < 1e-4 * fps else fps


def _mat(m) -> np.ndarray:
    return np.array(m, dtype=np.float64).reshape(4, 4)


# ----------------------------------------------------------------------------------------------- rigs


def _bone_order(arm) -> list:
    """Bones in breadth-first order from the roots, so every parent precedes its children."""
    roots = [b for b in arm.data.bones if b.parent is None]
    order, queue = [], list(roots)
    while queue:
        b = queue.pop(0)
        order.append(b)
        queue.extend(b.children)
    return order


def armature_props(arm) -> list:
    """Objects under ``arm`` with animation of their own (a prop parented to a bone), parents first.

    Their non-armature ancestors below ``arm`` come along, so every prop has its parent among the joints.
    """
    animated = [o for o in bpy.data.objects if o.type not in NOT_MOTION and _owned_actions(o) and _owner(o) is arm]
    keep = set()
    for o in animated:
        while o is not None and o is not arm:
            keep.add(o.name)
            o = o.parent
    order, queue = [], sorted((c for c in arm.children if c.name in keep), key=lambda o: o.name)
    while queue:
        o = queue.pop(0)
        order.append(o)
        queue.extend(sorted((c for c in o.children if c.name in keep), key=lambda c: c.name))
    return order


def _owner(obj):
    """The nearest armature above ``obj`` (None when there is none)."""
    obj = obj.parent
    while obj is not None and obj.type != "ARMATURE":
        obj = obj.parent
    return obj


def armature_rig(arm, limits: dict) -> dict:
    """Joints and rest frames of one armature object (Blender world frame); clips come from :func:`sample_armature`.

    Joints: the bones (breadth first), then the animated objects under the armature (props, see
    :func:`armature_props`), each the child of the bone it is parented to (or of its parent object; of the
    root joint when parented to the armature object itself). A prop's rest is its world matrix as loaded
    with the armature in its rest position.
    """
    bones = _bone_order(arm)
    if len(bones) == 0:
        raise ExtractError("no_skeleton", f"armature {arm.name!r} has no bones")
    virtual = sum(b.parent is None for b in bones) > 1
    names = ([arm.name] if virtual else []) + [b.name for b in bones]
    index = {b.name: i + int(virtual) for i, b in enumerate(bones)}
    parents = ([-1] if virtual else []) + [index[b.parent.name] if b.parent else (0 if virtual else -1) for b in bones]
    props = armature_props(arm)
    prop_index = {}
    for o in props:
        if o.parent is arm:
            parent = index[o.parent_bone] if o.parent_type == "BONE" and o.parent_bone in index else 0
        else:
            parent = prop_index[o.parent.name]
        prop_index[o.name] = len(names)
        names.append(o.name)
        parents.append(parent)
    if len(set(names)) != len(names):  # a prop named like a bone: keep both, the prop's name marked
        names = names[: len(names) - len(props)] + [f"{o.name}.object" for o in props]
    if len(names) > limits["max_joints"]:
        raise ExtractError("too_large", f"{len(names)} joints exceeds the limit of {limits['max_joints']}")
    a_rest = _mat(arm.matrix_world)
    rest = [a_rest] if virtual else []
    rest += [a_rest @ _mat(b.matrix_local) for b in bones]
    if props:
        saved = arm.data.pose_position
        arm.data.pose_position = "REST"
        bpy.context.view_layer.update()
        rest += [_mat(o.matrix_world) for o in props]
        arm.data.pose_position = saved
        bpy.context.view_layer.update()
    return {
        "kind": "armature",
        "name": arm.name,
        "joint_names": names,
        "parents": parents,
        "rest": np.stack(rest),
        "virtual_root": virtual,
        "clips": [],
        "warnings": [],
        "_index": index,
        "_props": props,
        "_prop_index": prop_index,
        "num_bone_joints": len(bones) + int(virtual),
    }


def _prop_actions(props, take: str) -> list[tuple]:
    """(prop, action) playing in armature take ``take``: the prop's take of the same name, else its only one."""
    out = []
    for o in props:
        own = _owned_actions(o)
        match = [a for name, a in own if name == take]
        if match:
            out.append((o, match[0]))
        elif len(own) == 1:
            out.append((o, own[0][1]))
    return out


def sample_armature(
    rig: dict,
    arm,
    all_armatures,
    fps: float,
    limits: dict,
    rest_take: bool = False,
    nla_timing: bool = False,
    key_poses: bool = True,
) -> None:
    """Append one clip per take of ``arm``: per frame, every joint's evaluated world matrix and its basis.

    ``nla_timing``: a take from an NLA strip plays as the strip does (its start, scale, repeat, reversal),
    for files whose NLA is the author's (``.blend``); importers' NLA stashes (glTF puts every animation's
    strip at frame 1 whatever its first key) are sampled as their actions, on the source's own clock.
    ``key_poses``: also evaluate the pose at every rotation key (for the formats whose rotations are
    slerped between keys, ``convert.SLERP_FORMATS``).

    ``rest_take``: an armature without takes gets one frame of its pose as loaded, named ``rest`` (what the
    native glTF reader writes for a skin no animation moves: the nodes' own pose).
    """
    index, virtual, j_count = rig["_index"], rig["virtual_root"], len(rig["joint_names"])
    src_fps = scene_fps()
    scaled = set()
    prefixes = {f'pose.bones["{bpy.utils.escape_identifier(name)}"].': j for name, j in index.items()}
    props, prop_index = rig.get("_props", []), rig.get("_prop_index", {})
    prop_saved = {o.name: _props(o) for o in props}

    def evaluate(frames, with_basis: bool):
        world = np.empty((len(frames), j_count, 4, 4))
        basis = np.empty_like(world) if with_basis else None
        if with_basis:
            basis[:] = np.eye(4)
        for t, f in enumerate(frames):
            set_frame(f)
            dg = bpy.context.evaluated_depsgraph_get()
            ev = arm.evaluated_get(dg)
            for o in props:
                world[t, prop_index[o.name]] = _mat(o.evaluated_get(dg).matrix_world)
            a = _mat(ev.matrix_world)
            if virtual:
                world[t, 0] = a
            for pb in ev.pose.bones:
                world[t, index[pb.name]] = a @ _mat(pb.matrix)
                if with_basis:
                    basis[t, index[pb.name]] = _mat(pb.matrix_basis)
        return world, basis

    takes = armature_takes(arm, all_armatures)
    if not takes and rest_take:
        world, basis = evaluate([float(bpy.context.scene.frame_current)], True)
        rig["clips"].append(
            {
                "name": "rest",
                "action": "",
                "frame_start": 0.0,
                "frame_end": 0.0,
                "world": world,
                "basis": basis,
                "frames": np.zeros(1),
                "key_frames": np.zeros(0),
                "key_world": np.zeros((0, j_count, 4, 4)),
                "key_mask": np.zeros((0, j_count), np.int8),
                "animated": [],
            }
        )
    for take, action in takes:
        for pb in arm.pose.bones:
            pb.matrix_basis.identity()
        strip = take_strip(arm, take)
        timed = nla_timing and strip is not None and strip_is_timed(strip)
        if timed:
            assign(arm, None)
            nla_state = play_strip(arm, strip)
        else:
            assign(arm, action)
        playing = _prop_actions(props, take)
        play_on(props, prop_saved, playing)
        span = (strip.frame_start, strip.frame_end) if timed else action.frame_range
        start, end = float(span[0]), float(span[1])
        start = min([start] + [float(a.frame_range[0]) for _, a in playing])
        end = max([end] + [float(a.frame_range[1]) for _, a in playing])
        frames = frame_grid(start, end, src_fps, fps, limits["max_frames"])
        world, basis = evaluate(frames, True)
        animated, rot = channel_keys(action, prefixes)
        if timed or not key_poses:  # a timed strip's keys are the action's, not the scene's (and .blend is
            rot = {}  # Blender's own curves): no key table
        for o, a in playing:
            a_set, a_rot = channel_keys(a, {"": prop_index[o.name]})
            animated |= a_set
            if key_poses and not timed:
                rot.update(a_rot)
        key_frames, key_mask = key_table(rot, j_count, start, end, 4 * limits["max_frames"])
        key_world, _ = evaluate(key_frames, False)
        if timed:
            stop_strip(arm, nla_state)
        if np.abs(np.linalg.norm(basis[..., :3, :3], axis=-2) - 1).max() > 1e-4:
            scaled.add(take)
        rig["clips"].append(
            {
                "name": take,
                "action": action.name,
                "frame_start": start,
                "frame_end": end,
                "world": world,
                "basis": basis,
                "frames": frames,
                "key_frames": key_frames,
                "key_world": key_world,
                "key_mask": key_mask,
                "animated": sorted(animated),
                "nla_strip": strip_timing(strip) if timed else None,
            }
        )
    assign(arm, None)
    for pb in arm.pose.bones:
        pb.matrix_basis.identity()
    for o in props:
        if o.animation_data is not None:
            assign(o, None)
        _restore(o, prop_saved[o.name])
    if scaled:
        rig["warnings"].append(f"{arm.name}: pose-bone scale dropped in {sorted(scaled)}")

"""Blender-side object rigs: rigid hierarchies of animated objects without an armature (bpy + numpy only).

The trees of objects that hold an animated object and no armature become one skeleton of objects (a virtual
scene root when there are several trees); each object's mesh is bound rigidly to its joint.
"""

from __future__ import annotations

import bpy
import numpy as np
from actions import _owned_actions, _props, _restore, assign, channel_keys, frame_grid, key_table, play_on, set_frame
from errors import ExtractError
from extract import NOT_MOTION, _mat, scene_fps


def _tree(obj) -> list:
    order, queue = [], [obj]
    while queue:
        o = queue.pop(0)
        order.append(o)
        queue.extend(sorted(o.children, key=lambda c: c.name))
    return order


def _under_armature(obj) -> bool:
    while obj is not None:
        if obj.type == "ARMATURE":
            return True
        obj = obj.parent
    return False


def object_rig(limits: dict) -> dict | None:
    """A skeleton of objects for animated rigid hierarchies that hold no armature, or None.

    Rest frames are the objects' world matrices as loaded; :func:`sample_objects` adds the clips.
    """
    objects = bpy.data.objects
    animated = [o for o in objects if o.type not in NOT_MOTION and _owned_actions(o) and not _under_armature(o)]
    if not animated:
        return None
    roots = []
    for o in animated:
        r = o
        while r.parent is not None:
            r = r.parent
        if r not in roots:
            roots.append(r)
    roots.sort(key=lambda o: o.name)
    virtual = len(roots) > 1
    objs = [o for r in roots for o in _tree(r)]
    index = {o.name: i + int(virtual) for i, o in enumerate(objs)}
    names = (["__scene_root__"] if virtual else []) + [o.name for o in objs]
    parents = ([-1] if virtual else []) + [index[o.parent.name] if o.parent else (0 if virtual else -1) for o in objs]
    if len(names) > limits["max_joints"]:
        raise ExtractError("too_large", f"{len(names)} joints exceeds the limit of {limits['max_joints']}")
    takes: dict[str, list] = {}
    for o in objs:
        for take, action in _owned_actions(o):
            takes.setdefault(take, []).append((o, action))
    _hold_first_frames(takes)
    rest = np.stack(([np.eye(4)] if virtual else []) + [_mat(o.matrix_world) for o in objs])
    return {
        "kind": "objects",
        "name": "__scene_root__" if virtual else roots[0].name,
        "joint_names": names,
        "parents": parents,
        "rest": rest,
        "virtual_root": virtual,
        "clips": [],
        "warnings": [],
        "_index": index,
        "_objects": objs,
        "_takes": takes,
    }


def _hold_first_frames(takes: dict[str, list]) -> None:
    """Put every animated object at the first frame of its first take and remove its animation.

    Blender keeps no static transform beside an animated one (loading evaluates the animation into the
    object's properties at whatever frame the scene is on), so an object's rest, and its pose in takes that
    do not animate it, is defined as where its own first take starts.
    """
    first: dict[str, tuple] = {}
    for members in takes.values():
        for o, action in members:
            first.setdefault(o.name, (o, action))
    for o, action in first.values():
        assign(o, action)
        set_frame(float(action.frame_range[0]))
        held = _props(o)
        assign(o, None)
        _restore(o, held)
    bpy.context.view_layer.update()


def sample_objects(rig: dict, fps: float, limits: dict, key_poses: bool = True) -> None:
    """One clip per take (an NLA track name or an action name) over the rig's objects."""
    objs, index = rig["_objects"], rig["_index"]
    saved = {o.name: _props(o) for o in objs}
    src_fps = scene_fps()
    for take, members in rig["_takes"].items():
        play_on(objs, saved, members)
        start = min(float(a.frame_range[0]) for _, a in members)
        end = max(float(a.frame_range[1]) for _, a in members)
        frames = frame_grid(start, end, src_fps, fps, limits["max_frames"])
        animated, rot = set(), {}
        for o, action in members:
            a_set, a_rot = channel_keys(action, {"": index[o.name]})
            animated |= a_set
            rot.update(a_rot if key_poses else {})
        key_frames, key_mask = key_table(rot, len(rig["joint_names"]), start, end, 4 * limits["max_frames"])
        world, key_world = _evaluate_objects(rig, frames), _evaluate_objects(rig, key_frames)
        rig["clips"].append(
            {
                "name": take,
                "action": ",".join(sorted({a.name for _, a in members})),
                "frame_start": start,
                "frame_end": end,
                "world": world,
                "basis": None,
                "frames": frames,
                "key_frames": key_frames,
                "key_world": key_world,
                "key_mask": key_mask,
                "animated": sorted(animated),
            }
        )
    for o in objs:
        if o.animation_data is not None:
            assign(o, None)
        _restore(o, saved[o.name])


def _evaluate_objects(rig: dict, frames) -> np.ndarray:
    """World matrices ``(T, J, 4, 4)`` of the rig's objects at scene ``frames``."""
    world = np.empty((len(frames), len(rig["joint_names"]), 4, 4))
    for t, f in enumerate(frames):
        set_frame(f)
        dg = bpy.context.evaluated_depsgraph_get()
        if rig["virtual_root"]:
            world[t, 0] = np.eye(4)
        for o in rig["_objects"]:
            world[t, rig["_index"][o.name]] = _mat(o.evaluated_get(dg).matrix_world)
    return world

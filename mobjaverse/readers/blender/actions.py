"""Blender-side actions and takes: which actions animate what, NLA strips, key tables, sampling frames.

Runs inside the Blender environment (bpy + numpy only). Blender 5 keeps F-curves in channel bags per slot.
"""

from __future__ import annotations

import math

import bpy
import numpy as np
from errors import ExtractError


def _channelbag(action, slot):
    from bpy_extras import anim_utils

    return anim_utils.action_get_channelbag_for_slot(action, slot)


def _fcurve_paths(action) -> set[str]:
    paths = set()
    for slot in action.slots:
        bag = _channelbag(action, slot)
        if bag is not None:
            paths.update(fc.data_path for fc in bag.fcurves)
    return paths


def has_keys(action) -> bool:
    """Whether any F-curve of ``action`` has a keyframe (FBX takes without curves import as empty actions)."""
    for slot in action.slots:
        bag = _channelbag(action, slot)
        if bag is not None and any(len(fc.keyframe_points) for fc in bag.fcurves):
            return True
    return False


def _owned_actions(obj) -> list[tuple[str, object]]:
    """(take name, action) for the object's active action and every NLA strip's action that has keys."""
    ad = obj.animation_data
    out = []
    if ad is None:
        return out
    in_strips = set()
    for track in ad.nla_tracks:
        for strip in track.strips:
            if strip.action is not None:
                name = track.name if len(track.strips) == 1 else f"{track.name}/{strip.name}"
                out.append((name, strip.action))
                in_strips.add(strip.action.name)
    if ad.action is not None and ad.action.name not in in_strips:
        out.insert(0, (ad.action.name, ad.action))
    return [(name, a) for name, a in out if has_keys(a)]


def take_strip(obj, take: str):
    """The NLA strip a take of :func:`_owned_actions` came from, or None (an active or unowned action)."""
    ad = obj.animation_data
    if ad is None:
        return None
    for track in ad.nla_tracks:
        for strip in track.strips:
            name = track.name if len(track.strips) == 1 else f"{track.name}/{strip.name}"
            if name == take and strip.action is not None:
                return strip
    return None


def strip_is_timed(strip) -> bool:
    """Whether the strip plays its action other than as is: moved, scaled, repeated or reversed."""
    return (
        abs(strip.frame_start - strip.action_frame_start) > 1e-6
        or abs(strip.scale - 1) > 1e-6
        or abs(strip.repeat - 1) > 1e-6
        or strip.use_reverse
    )


def strip_timing(strip) -> dict:
    return {
        "frame_start": float(strip.frame_start),
        "frame_end": float(strip.frame_end),
        "scale": float(strip.scale),
        "repeat": float(strip.repeat),
        "action_frame_start": float(strip.action_frame_start),
        "action_frame_end": float(strip.action_frame_end),
        "reversed": bool(strip.use_reverse),
    }


def play_strip(obj, strip) -> list:
    """Evaluate ``obj`` through its NLA with only ``strip`` playing (its start, scale and repeat kept).

    Returns what to give :func:`stop_strip` to restore the mute flags.
    """
    ad = obj.animation_data
    ad.action = None
    ad.use_nla = True
    saved = []
    for track in ad.nla_tracks:
        saved.append((track, track.mute, track.is_solo, [(s, s.mute) for s in track.strips]))
        track.is_solo = False
        track.mute = strip not in list(track.strips)
        for s in track.strips:
            s.mute = s != strip
    return saved


def stop_strip(obj, saved: list) -> None:
    for track, mute, solo, strips in saved:
        track.mute, track.is_solo = mute, solo
        for s, m in strips:
            s.mute = m
    obj.animation_data.use_nla = False


def armature_takes(arm, all_armatures) -> list[tuple[str, object]]:
    """Every action that animates ``arm``: its own (active or NLA) plus unowned actions keyed on its bones.

    FBX takes other than the first arrive as actions nobody uses; they are claimed by the armature whose
    bone names they key (by the first such armature when several share names).
    """
    takes = _owned_actions(arm)
    seen = {a.name for _, a in takes}
    owned_anywhere = set()
    for ob in bpy.data.objects:
        owned_anywhere.update(a.name for _, a in _owned_actions(ob))
    bone_paths = {f'pose.bones["{b.name}"]' for b in arm.data.bones}
    for action in bpy.data.actions:
        if action.name in seen or action.name in owned_anywhere or not has_keys(action):
            continue
        prefixes = {p.split("]", 1)[0] + "]" for p in _fcurve_paths(action) if p.startswith("pose.bones[")}
        if not prefixes or not prefixes <= bone_paths:
            continue
        first = next((a for a in all_armatures if prefixes <= {f'pose.bones["{b.name}"]' for b in a.data.bones}), None)
        if first is arm:
            takes.append((action.name, action))
            seen.add(action.name)
    return takes


def assign(obj, action) -> None:
    """Make ``action`` the object's only evaluated animation (NLA off), picking a slot Blender 5 accepts."""
    ad = obj.animation_data or obj.animation_data_create()
    ad.use_nla = False
    ad.action = action
    if action is not None and ad.action_slot is None:
        suitable = list(ad.action_suitable_slots)
        if suitable:
            ad.action_slot = suitable[0]
        elif len(action.slots):
            ad.action_slot = action.slots[0]


def frame_grid(start: float, end: float, src_fps: float, fps: float, max_frames: int) -> np.ndarray:
    """Scene frames from ``start`` to ``end`` sampled every ``1/fps`` seconds (end included when on the grid)."""
    n = int(math.floor((end - start) / src_fps * fps + 1e-4)) + 1  # frame ranges are float32
    if n > max_frames:
        raise ExtractError("too_large", f"{n} frames exceeds the limit of {max_frames}")
    return start + np.arange(n, dtype=np.float64) * (src_fps / fps)


def set_frame(f: float) -> None:
    whole = math.floor(f)
    bpy.context.scene.frame_set(int(whole), subframe=float(f - whole))


ROTATION_PROPS = ("rotation_quaternion", "rotation_euler", "rotation_axis_angle")
#: per key of a joint's rotation: 1 when the segment after it is LINEAR, 2 otherwise (CONSTANT, BEZIER...)
KEY_LINEAR, KEY_OTHER = 1, 2


def channel_keys(action, joint_of_prefix: dict[str, int]) -> tuple[set[int], dict[int, dict[float, int]]]:
    """Which joints ``action`` animates, and per joint the frames of its rotation keys with their segment kind.

    ``joint_of_prefix`` maps a data-path prefix (``'pose.bones["Hip"].'`` for a bone, ``''`` for an object's
    own transform) to a joint index. A rotation key is LINEAR only when every component's key there is.
    """
    animated: set[int] = set()
    rot: dict[int, dict[float, int]] = {}
    for slot in action.slots:
        bag = _channelbag(action, slot)
        if bag is None:
            continue
        for fc in bag.fcurves:
            path = fc.data_path
            cut = path.rfind(".") + 1
            j = joint_of_prefix.get(path[:cut])
            if j is None or not len(fc.keyframe_points):
                continue
            animated.add(j)
            if path[cut:] not in ROTATION_PROPS:
                continue
            keys = rot.setdefault(j, {})
            for kp in fc.keyframe_points:
                f = float(kp.co[0])
                kind = KEY_LINEAR if kp.interpolation == "LINEAR" else KEY_OTHER
                keys[f] = max(keys.get(f, 0), kind)
    return animated, rot


def key_table(rot: dict[int, dict[float, int]], j_count: int, start: float, end: float, max_keys: int):
    """Union of rotation key frames in ``[start, end]`` ``(K,)`` and a ``(K, J)`` int8 mask of whose keys they are."""
    frames = sorted({f for keys in rot.values() for f in keys if start - 1e-4 <= f <= end + 1e-4})
    if len(frames) > max_keys:
        raise ExtractError("too_large", f"{len(frames)} rotation key times exceeds the limit of {max_keys}")
    at = {f: i for i, f in enumerate(frames)}
    mask = np.zeros((len(frames), j_count), dtype=np.int8)
    for j, keys in rot.items():
        for f, kind in keys.items():
            if f in at:
                mask[at[f], j] = kind
    return np.asarray(frames, dtype=np.float64), mask


def _props(o) -> tuple:
    return (
        tuple(o.location),
        o.rotation_mode,
        tuple(o.rotation_quaternion),
        tuple(o.rotation_euler),
        tuple(o.rotation_axis_angle),
        tuple(o.scale),
    )


def _restore(o, saved) -> None:
    loc, mode, q, e, aa, s = saved
    o.location, o.rotation_mode, o.scale = loc, mode, s
    o.rotation_quaternion, o.rotation_euler, o.rotation_axis_angle = q, e, aa


def play_on(objects, saved: dict, playing) -> None:
    """``objects`` back to their ``saved`` transforms (``{name: _props(o)}``) with no action, then each
    ``(object, action)`` of ``playing`` assigned: one take's object animation, from a clean start."""
    for o in objects:
        _restore(o, saved[o.name])
        if o.animation_data is not None:
            assign(o, None)
    for o, action in playing:
        assign(o, action)

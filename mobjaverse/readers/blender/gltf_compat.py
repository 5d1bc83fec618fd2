"""glTF CUBICSPLINE curves as the file specifies them; runs inside the Blender environment (bpy only).

Blender 5.0.1's glTF importer keeps only the values of a CUBICSPLINE sampler and gives the Bezier keys
automatic handles, so between keys the curve is Blender's guess, not the file's Hermite spline (up to 0.8 %
of the extent on ``07_nla-anim.gltf``). A cubic Bezier segment whose handles sit at a third of the interval,
``P1 = p0 + m0 dt / 3`` and ``P2 = p1 - m1 dt / 3``, is exactly the Hermite segment with tangents ``m0, m1``,
so after the importer has built a channel's F-curves the handles are set from the file's tangents.

The tangents go through the same conversion as the values (glTF Y-up to Blender Z-up, the importer's
rotation corrections, a bone's edit-bone frame), but only its linear part: the conversions are linear maps
plus constant offsets (translations), and quaternion products with constants (rotations), so the tangent of
the converted curve is the converted tangent. Rotation keys the importer flips to the shorter arc get their
tangents flipped with them. Scale curves are not touched (the motion drops scale).
"""

from __future__ import annotations

import bpy

_PATHS = ("translation", "rotation")


def _linear_part(gltf, vnode, path: str):
    """The linear map the importer applies to a channel's values (constant offsets left out)."""
    from io_scene_gltf2.blender.imp.vnode import VNode

    bone = vnode.type == VNode.Bone
    if path == "translation":

        def conv(x):
            v = vnode.base_locs_to_final_locs([gltf.loc_gltf_to_blender(x)])[0]
            return vnode.editbone_rot.conjugated() @ v if bone else v

    else:

        def conv(q):
            r = vnode.base_rots_to_final_rots([gltf.quaternion_gltf_to_blender(q)])[0]
            return vnode.editbone_rot.conjugated() @ r if bone else r

    return conv


def _set_handles(fcurves, frames, values, tangents_in, tangents_out, fps: float) -> None:
    n = len(frames)
    for i, fc in enumerate(fcurves):
        if fc is None or len(fc.keyframe_points) != n:
            continue
        for k, kp in enumerate(fc.keyframe_points):
            dt_prev = frames[k] - frames[k - 1] if k > 0 else 1.0
            dt_next = frames[k + 1] - frames[k] if k + 1 < n else 1.0
            kp.handle_left_type = kp.handle_right_type = "FREE"
            kp.handle_left = (frames[k] - dt_prev / 3, values[k][i] - tangents_in[k][i] * dt_prev / (3 * fps))
            kp.handle_right = (frames[k] + dt_next / 3, values[k][i] + tangents_out[k][i] * dt_next / (3 * fps))
        fc.update()


def patch_gltf_importer() -> bool:
    """Install the CUBICSPLINE tangent fix on the importer's channel reader (once); returns whether installed."""
    try:
        from io_scene_gltf2.blender.imp import animation_node
        from io_scene_gltf2.io.imp.gltf2_io_binary import BinaryData
    except ImportError:
        return False
    anim_cls = animation_node.BlenderNodeAnim
    original = anim_cls.do_channel
    if getattr(original, "_mobjaverse", False):
        return True
    make_fcurve = animation_node.make_fcurve

    def do_channel(gltf, anim_idx, node_idx, channel):
        sampler = gltf.data.animations[anim_idx].samplers[channel.sampler]
        path = channel.target.path
        if sampler.interpolation != "CUBICSPLINE" or path not in _PATHS:
            return original(gltf, anim_idx, node_idx, channel)
        made = []

        def capture(*args, **kwargs):
            fc = make_fcurve(*args, **kwargs)
            made.append(fc)
            return fc

        animation_node.make_fcurve = capture
        try:
            result = original(gltf, anim_idx, node_idx, channel)
        finally:
            animation_node.make_fcurve = make_fcurve
        keys = BinaryData.get_data_from_accessor(gltf, sampler.input)
        data = BinaryData.get_data_from_accessor(gltf, sampler.output)
        conv = _linear_part(gltf, gltf.vnodes[node_idx], path)
        fps = bpy.context.scene.render.fps * bpy.context.scene.render.fps_base  # as the importer computes it
        frames = [float(k[0]) * fps for k in keys]
        t_in, vals, t_out = ([conv(v) for v in data[o::3]] for o in (0, 1, 2))
        if path == "rotation":  # the importer flips adjacent antipodal keys; flip their tangents alike
            for k in range(1, len(vals)):
                if vals[k].dot(vals[k - 1]) < 0:
                    vals[k], t_in[k], t_out[k] = -vals[k], -t_in[k], -t_out[k]
        # the F-curves hold the converted values (with a translation's constant offset): read them back
        values = [[fc.keyframe_points[k].co[1] if fc is not None else 0.0 for fc in made] for k in range(len(frames))]
        _set_handles(made, frames, values, t_in, t_out, fps)
        return result

    do_channel._mobjaverse = True
    anim_cls.do_channel = staticmethod(do_channel)
    return True

"""Work-arounds for Blender's FBX add-on; runs inside the Blender environment (bpy only).

Blender 5.0.1's FBX importer fails on every file that holds a light: its light reader ends with
``lamp.cycles.cast_shadow = ...``, a Cycles property Blender 5 no longer has, so the import stops with an
``AttributeError`` before any armature or animation is read. Lights and cameras carry nothing of the motion,
so the light reader is replaced by one that makes a plain light data-block of the file's name (its object,
transform and parenting are still created by the importer; only the light's shading settings are not read).
The patch is applied only when the add-on's own reader would fail, so a fixed add-on is used as it is.

The add-on also reads every animation curve as linear between its keys; :func:`patch_fbx_curves` makes it
read each curve by the file's own rules at the times the Blender path samples (``fbx_curves.py``).
"""

from __future__ import annotations

import bpy
import numpy as np

#: FBX ``LightType`` enum -> Blender light type (FBX SDK: 0 point, 1 directional, 2 spot, 3 area, 4 volume).
_LIGHT_TYPES = {0: "POINT", 1: "SUN", 2: "SPOT", 3: "AREA"}
#: id of an FBX curve element -> the first key time of its take (filled while the add-on reads animations)
_TAKE_START: dict[int, float] = {}


def _light_reader_broken() -> bool:
    """Whether a light's Cycles settings lack ``cast_shadow`` (the attribute the add-on writes)."""
    probe = bpy.data.lights.new("__mobjaverse_probe__", "POINT")
    try:
        return hasattr(probe, "cycles") and not hasattr(probe.cycles, "cast_shadow")
    finally:
        bpy.data.lights.remove(probe)


def _light_type(import_fbx, fbx_tmpl, fbx_obj) -> str:
    props = (
        import_fbx.elem_find_first(fbx_obj, b"Properties70"),
        import_fbx.elem_find_first(fbx_tmpl, b"Properties70", import_fbx.fbx_elem_nil),
    )
    try:
        code = import_fbx.elem_props_get_enum(props, b"LightType", 0)
    except Exception:  # noqa: BLE001  a malformed property gives the default type, never a failed import
        code = 0
    return _LIGHT_TYPES.get(code, "POINT")


def patch_fbx_importer() -> bool:
    """Install the light-reader work-around when this Blender needs it; returns whether it is installed.

    Called before every FBX import: cheap once installed, and safe if an add-on reload restored the original.
    """
    from io_scene_fbx import import_fbx

    if getattr(import_fbx.blen_read_light, "_mobjaverse", False):
        return True
    if not _light_reader_broken():
        return False

    def read_light(fbx_tmpl, fbx_obj, settings):
        name = import_fbx.elem_name_ensure_class(fbx_obj, b"NodeAttribute")
        return bpy.data.lights.new(name=name, type=_light_type(import_fbx, fbx_tmpl, fbx_obj))

    read_light._mobjaverse = True
    import_fbx.blen_read_light = read_light
    return True


def patch_fbx_curves(fps: float) -> None:
    """Make the add-on's curve reader return each curve evaluated by FBX rules at its keys and output times.

    ``fps``: the Blender path's output rate for this file (sample times are multiples of ``1 / fps``).
    """
    import fbx_curves
    from io_scene_fbx import import_fbx

    original = getattr(import_fbx.blen_read_animation_curve, "_mobjaverse_original", None)
    original = original or import_fbx.blen_read_animation_curve

    def read_curve(fbx_curve):
        times, values = original(fbx_curve)
        if len(times) < 2:
            return times, values

        def prop(name):
            el = import_fbx.elem_find_first(fbx_curve, name)
            return None if el is None else import_fbx.parray_as_ndarray(import_fbx.elem_prop_first(el))

        raw_times = prop(b"KeyTime")
        if raw_times is None or len(raw_times) != len(times) or np.any(raw_times != times):
            return times, values  # the add-on repaired an invalid curve: keep its reading
        flags, data = fbx_curves.key_attributes(
            len(times), prop(b"KeyAttrFlags"), prop(b"KeyAttrDataFloat"), prop(b"KeyAttrRefCount")
        )
        at = fbx_curves.sample_times(times, fps, [_TAKE_START.get(id(fbx_curve), 0.0)])
        return at, fbx_curves.evaluate(times, values, flags, data, at).astype(values.dtype)

    read_curve._mobjaverse_original = original
    import_fbx.blen_read_animation_curve = read_curve


def _take_starts(import_fbx, stacks) -> dict[int, float]:
    """For every curve of every take (animation stack), the take's first key time (FBX time units).

    ``stacks``: the add-on's ``{stack: ((element, _), {layer: ((element, _), {item: curve nodes})})}``.
    """
    out: dict[int, float] = {}
    for _stack, (_data, layers) in stacks.items():
        curves = []
        for _layer, (_ldata, items) in layers.items():
            for cnodes in items.values():
                for curve_map, _prop in cnodes.values():
                    curves += [acdata for (acdata, _blen), _channel in curve_map.values()]
        firsts = []
        for c in curves:
            el = import_fbx.elem_find_first(c, b"KeyTime")
            keys = None if el is None else import_fbx.parray_as_ndarray(import_fbx.elem_prop_first(el))
            if keys is not None and len(keys):
                firsts.append(float(keys[0]))
        if firsts:
            out.update({id(c): min(firsts) for c in curves})
    return out


def patch_fbx_bone_props() -> None:
    """Keep the animation of meshes parented to a bone (props), which the add-on skips on purpose; and tell
    :func:`patch_fbx_curves` where each take starts.

    The add-on's animation reader ignores every mesh whose parent is an armature, to avoid animating
    skinned meshes; a mesh parented to a *bone* is a rigid prop whose own curves matter. Around the reader,
    such meshes are detached from their armature (the reader builds their actions from the FBX transforms,
    not from the Blender parent) and attached again as they were.
    """
    from io_scene_fbx import import_fbx

    original = getattr(import_fbx.blen_read_animations, "_mobjaverse_original", None)
    original = original or import_fbx.blen_read_animations

    def read_animations(fbx_tmpl_astack, fbx_tmpl_alayer, stacks, *args, **kwargs):
        _TAKE_START.clear()
        _TAKE_START.update(_take_starts(import_fbx, stacks))
        props = [
            (o, o.parent, o.parent_bone, o.matrix_parent_inverse.copy())
            for o in bpy.data.objects
            if o.type == "MESH" and o.parent is not None and o.parent.type == "ARMATURE" and o.parent_type == "BONE"
        ]
        for o, *_ in props:
            o.parent = None
        try:
            return original(fbx_tmpl_astack, fbx_tmpl_alayer, stacks, *args, **kwargs)
        finally:
            _TAKE_START.clear()
            for o, parent, bone, inverse in props:
                o.parent, o.parent_type, o.parent_bone = parent, "BONE", bone
                o.matrix_parent_inverse = inverse

    read_animations._mobjaverse_original = original
    import_fbx.blen_read_animations = read_animations


def patch_image_loading(base: str) -> None:
    """Keep the FBX add-on's image loader inside ``base``, the folder of the file being imported.

    The add-on hands every texture path an FBX names to ``bpy_extras.image_utils.load_image``, which tries the
    path as given (absolute or relative), then beside the file, and can search folders recursively: a hostile
    FBX would have Blender open any readable file. Here a path is resolved against ``base`` once; inside it the
    original loader runs with no search, outside it a placeholder image is made instead (its pixels never read;
    data embedded in the FBX itself is still attached by the add-on).
    """
    import os

    from bpy_extras import image_utils

    original = getattr(image_utils.load_image, "_mobjaverse_original", image_utils.load_image)
    root = os.path.realpath(base)

    def load_image(imagepath, dirname="", place_holder=False, recursive=False, **kw):
        path = imagepath if os.path.isabs(imagepath) else os.path.join(dirname or root, imagepath)
        real = os.path.realpath(path)
        if real == root or real.startswith(root + os.sep):
            return original(real, dirname=root, place_holder=place_holder, recursive=False, **kw)
        print(f"mobjaverse: texture {imagepath!r} is outside the file's folder: not opened")
        return bpy.data.images.new(os.path.basename(imagepath) or "texture", 1, 1)

    load_image._mobjaverse_original = original
    image_utils.load_image = load_image

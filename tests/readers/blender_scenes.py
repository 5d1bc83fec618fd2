"""Builds small .blend fixtures for the Blender tests; run by the Blender environment's python, by path.

    python blender_scenes.py OUT_DIR MARKER_TEXT MARKER_DRIVER

Writes into OUT_DIR:
- ``hostile.blend``: an animated two-bone armature plus a text block registered to run on load
  (``use_module``) and a scripted driver, each of which writes its marker file when Python is allowed;
- ``mesh_only.blend``: one mesh, no armature, no animation;
- ``two_rigs.blend``: two armatures, each with its own action (2 and 3 bones).
- ``nla_timing.blend``: a 2-bone armature whose action (frames 1-11) plays only through an NLA strip that
  starts at frame 21, is scaled by 2 and repeated twice (scene frames 21-61);
- ``props.blend``: an armature animated as a whole (its object moves) and in its bones, with a cube
  parented to a bone that has an action of its own (scene frames 1-11);
- ``nla_timing.fbx``, ``props.fbx``: the same two scenes exported by Blender's FBX exporter (baked as played);
- ``light_rig.fbx``: exported by Blender's FBX exporter: a 2-bone armature with an action, an animated point
  light and a camera; ``light_rig_stock_import.txt`` says how the stock FBX importer fares on it.
"""

import sys

import bpy


def _armature(name: str, n_bones: int, x: float):
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (x, 0.0, 0.0)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(n_bones):
        b = data.edit_bones.new(f"{name}_b{i}")
        b.head, b.tail = (0.0, 0.0, float(i)), (0.0, 0.0, float(i + 1))
        b.parent = parent
        parent = b
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _animate(obj, bone: str, frames=((1, 0.0), (11, 1.0))):
    pb = obj.pose.bones[bone]
    pb.rotation_mode = "XYZ"
    for f, angle in frames:
        pb.rotation_euler = (angle, 0.0, 0.0)
        pb.keyframe_insert("rotation_euler", frame=f)
    obj.animation_data.action.name = f"{obj.name}Action"


def _export_fbx(path: str) -> None:
    """The scene as Blender's FBX exporter bakes it: one take over the scene's frames, as the file plays."""
    bpy.ops.export_scene.fbx(
        filepath=path,
        object_types={"ARMATURE", "MESH", "EMPTY"},
        bake_anim=True,
        bake_anim_use_all_actions=False,
        bake_anim_use_nla_strips=False,
        bake_anim_force_startend_keying=True,
        add_leaf_bones=False,
    )


def _reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False


def main():
    out, marker_text, marker_driver = sys.argv[-3:]
    _reset()
    rig = _armature("Rig", 2, 0.0)
    _animate(rig, "Rig_b1")
    text = bpy.data.texts.new("autorun.py")
    text.write(f"open({marker_text!r}, 'w').write('text block ran')\n")
    text.use_module = True
    fcurve = rig.driver_add("location", 0)
    fcurve.driver.type = "SCRIPTED"
    fcurve.driver.expression = f"open({marker_driver!r}, 'w').write('driver ran') * 0"
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/hostile.blend")

    _reset()
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/mesh_only.blend")

    _reset()
    _animate(_armature("Left", 2, -2.0), "Left_b1")
    _animate(_armature("Right", 3, 2.0), "Right_b2", ((1, 0.0), (21, -0.5)))
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/two_rigs.blend")

    _reset()
    rig = _armature("Rig", 2, 0.0)
    _animate(rig, "Rig_b1")
    action = rig.animation_data.action
    track = rig.animation_data.nla_tracks.new()
    track.name = "Swing"
    strip = track.strips.new("Swing", 21, action)
    strip.scale, strip.repeat = 2.0, 2.0
    rig.animation_data.action = None
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 21, int(strip.frame_end)
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/nla_timing.blend")
    _export_fbx(f"{out}/nla_timing.fbx")

    _reset()
    rig = _armature("Rig", 2, 0.0)
    _animate(rig, "Rig_b1")
    for f, y in ((1, 0.0), (11, 3.0)):  # the armature object itself moves and turns
        rig.location = (0.0, y, 0.0)
        rig.rotation_euler = (0.0, 0.0, 0.3 * y)
        rig.keyframe_insert("location", frame=f)
        rig.keyframe_insert("rotation_euler", frame=f)
    bpy.ops.mesh.primitive_cube_add(size=0.2)
    cube = bpy.context.active_object
    cube.name = "Prop"
    cube.parent, cube.parent_type, cube.parent_bone = rig, "BONE", "Rig_b1"
    for f, z in ((1, 0.0), (6, 0.5), (11, 0.2)):
        cube.location = (0.3, z, 0.0)
        cube.rotation_euler = (0.0, 0.0, 2 * z)
        cube.keyframe_insert("location", frame=f)
        cube.keyframe_insert("rotation_euler", frame=f)
    cube.animation_data.action.name = "PropAction"
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 11
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/props.blend")
    _export_fbx(f"{out}/props.fbx")

    _reset()
    _animate(_armature("Rig", 2, 0.0), "Rig_b1")
    light = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    bpy.context.scene.collection.objects.link(light)
    for f, z in ((1, 2.0), (11, 4.0)):
        light.location = (1.0, 0.0, z)
        light.keyframe_insert("location", frame=f)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 11
    camera = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    camera.location = (0.0, -5.0, 1.0)
    bpy.context.scene.collection.objects.link(camera)
    bpy.ops.export_scene.fbx(
        filepath=f"{out}/light_rig.fbx",
        object_types={"ARMATURE", "LIGHT", "CAMERA"},
        bake_anim=True,
        bake_anim_use_all_actions=False,
        bake_anim_use_nla_strips=False,
        add_leaf_bones=False,
    )
    _reset()
    try:
        bpy.ops.import_scene.fbx(filepath=f"{out}/light_rig.fbx")
        stock = "imported"
    except Exception as e:  # noqa: BLE001  recorded for the test, which checks the work-around is needed
        stock = f"failed: {type(e).__name__}: {e}"
    with open(f"{out}/light_rig_stock_import.txt", "w") as f:
        f.write(stock)


if __name__ == "__main__":
    main()

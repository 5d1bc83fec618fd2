"""The FBX export worker: run by the Blender environment's python (bpy), never imported by the main process.

    python fbx_worker.py JOB.json

``JOB.json`` names ``glb`` (the clip as this project's glTF writer wrote it: skinned mesh, skin, armature
and one animation), ``out`` (the ``.fbx`` to write), ``fps``, ``frames`` and ``name`` (the take's). The
worker imports the glTF into an empty scene, sets the scene's frame rate and range to the clip's and writes a
binary FBX 7.4 with Blender's exporter: the armature, the skinned mesh and one take baked on every frame, in
metres, Y up. Nothing from an asset is executed: the input is the project's own glTF. It prints one JSON line
``{"ok": true}`` or ``{"ok": false, "message": ...}`` as its last line.
"""

from __future__ import annotations

import json
import math
import sys
import traceback


def _export(job: dict) -> None:
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    fps = float(job["fps"])
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps {fps} is not a positive number")
    # the glTF importer puts key times on frames at the scene's rate: set it first
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / fps
    bpy.ops.import_scene.gltf(filepath=job["glb"])
    scene.name = str(job.get("name") or "clip")  # the exporter names the take after the scene
    # the importer draws bones with a shape mesh of its own: not part of the character
    for arm in (o for o in scene.objects if o.type == "ARMATURE"):
        for pb in arm.pose.bones:
            pb.custom_shape = None
    for ob in [o for o in bpy.data.objects if o.type == "MESH"]:
        if not any(m.type == "ARMATURE" for m in ob.modifiers):
            bpy.data.objects.remove(ob, do_unlink=True)
    scene.frame_start = 0
    scene.frame_end = max(0, int(job["frames"]) - 1)
    # glTF keys sit at t = i / fps; the importer places them on scene frames at the scene's rate
    for arm in (o for o in scene.objects if o.type == "ARMATURE"):
        ad = arm.animation_data
        if ad is not None and ad.action is None and len(bpy.data.actions):
            ad.action = bpy.data.actions[0]
    bpy.ops.export_scene.fbx(
        filepath=job["out"],
        use_selection=False,
        object_types={"ARMATURE", "MESH"},
        apply_unit_scale=True,
        apply_scale_options="FBX_SCALE_NONE",
        axis_forward="-Z",
        axis_up="Y",
        add_leaf_bones=False,
        primary_bone_axis="Y",
        secondary_bone_axis="X",
        bake_anim=True,
        bake_anim_use_all_bones=True,
        bake_anim_use_nla_strips=False,
        bake_anim_use_all_actions=False,
        bake_anim_force_startend_keying=True,
        bake_anim_step=1.0,
        bake_anim_simplify_factor=0.0,
        path_mode="COPY",
        embed_textures=True,
    )


def main(argv: list[str]) -> int:
    try:
        with open(argv[1]) as fh:
            job = json.load(fh)
        _export(job)
        answer = {"ok": True}
    except Exception as e:  # reported to the main process, which raises it with the log's path
        traceback.print_exc()
        answer = {"ok": False, "message": f"{type(e).__name__}: {e}"}
    sys.stdout.write("\n" + json.dumps(answer) + "\n")
    sys.stdout.flush()
    return 0 if answer["ok"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""Run inside the Blender environment: import each glTF given after ``--`` into an empty scene and print what
Blender made of it, one JSON line per file (lines Blender itself prints do not start with ``{``)."""

import json
import sys

import bpy

for path in sys.argv[sys.argv.index("--") + 1 :]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        bpy.ops.import_scene.gltf(filepath=path)
    except Exception as e:  # noqa: BLE001 - reported per file, the next one still runs
        print(json.dumps({"path": path, "error": str(e)}))
        continue
    objs = list(bpy.data.objects)
    arms = [o for o in objs if o.type == "ARMATURE"]
    skinned = [o for o in objs if o.type == "MESH" and any(m.type == "ARMATURE" and m.object for m in o.modifiers)]
    actions = [a for a in (o.animation_data.action if o.animation_data else None for o in arms) if a is not None]
    scene = bpy.context.scene
    print(
        json.dumps(
            {
                "path": path,
                "armatures": len(arms),
                "bones": sum(len(a.data.bones) for a in arms),
                "meshes": sum(o.type == "MESH" for o in objs),
                "skinned_meshes": len(skinned),
                "images": len(bpy.data.images),
                "actions": len(actions),
                "seconds": max(
                    (
                        (a.frame_range[1] - a.frame_range[0]) * scene.render.fps_base / scene.render.fps
                        for a in actions
                    ),
                    default=None,
                ),
            }
        )
    )

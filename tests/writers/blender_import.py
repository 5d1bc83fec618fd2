"""Run inside the Blender environment: import glTF files and print what Blender made of each, as JSON lines."""

import json
import sys

import bpy

for path in sys.argv[sys.argv.index("--") + 1 :]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    objs = list(bpy.data.objects)
    arms = [o for o in objs if o.type == "ARMATURE"]
    skinned = [o for o in objs if o.type == "MESH" and any(m.type == "ARMATURE" and m.object for m in o.modifiers)]
    action = arms[0].animation_data.action if arms and arms[0].animation_data else None
    print(
        json.dumps(
            {
                "path": path,
                "armatures": len(arms),
                "bones": [len(a.data.bones) for a in arms],
                "empties": sum(o.type == "EMPTY" for o in objs),
                "skinned_meshes": len(skinned),
                "vertex_groups": [len(o.vertex_groups) for o in skinned],
                "materials": [len(o.material_slots) for o in skinned],
                "textures": sum(1 for n in bpy.data.images),
                "action": action.name if action else None,
                "frame_range": list(action.frame_range) if action else None,
                "seconds": (
                    (action.frame_range[1] - action.frame_range[0])
                    * bpy.context.scene.render.fps_base
                    / bpy.context.scene.render.fps
                )
                if action
                else None,
            }
        )
    )

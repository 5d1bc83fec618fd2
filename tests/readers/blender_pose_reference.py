"""Blender's own evaluated pose of a .blend as it plays; run by the Blender environment's python, by path.

    python blender_pose_reference.py FILE.blend OUT.json

Writes ``{"frames": [...], "positions": {name: [[x, y, z] per frame]}}``: the world head of every pose bone
and the world origin of every other object, at every scene frame from the scene's start to its end, with
the file's animation as it plays (active actions and NLA as saved). Blender's frame (Z up).
"""

import json
import sys

import bpy


def main():
    path, out = sys.argv[-2:]
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False, use_scripts=False)
    scene = bpy.context.scene
    frames = list(range(scene.frame_start, scene.frame_end + 1))
    positions: dict[str, list] = {}
    for f in frames:
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        for obj in bpy.data.objects:
            ev = obj.evaluated_get(dg)
            if obj.type == "ARMATURE":
                for pb in ev.pose.bones:
                    positions.setdefault(pb.name, []).append(list(ev.matrix_world @ pb.head))
            else:
                positions.setdefault(obj.name, []).append(list(ev.matrix_world.translation))
    with open(out, "w") as f:
        json.dump({"frames": frames, "positions": positions}, f)


if __name__ == "__main__":
    main()

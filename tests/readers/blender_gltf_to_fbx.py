"""Run by the Blender environment's python: import a glTF file and export it as binary FBX with Blender's own
exporter (baked takes), for the native FBX reader's cross-check on rigid object animation.

    python blender_gltf_to_fbx.py IN.gltf OUT.fbx
"""

import sys

import bpy

src, dst = sys.argv[-2], sys.argv[-1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
bpy.ops.export_scene.fbx(
    filepath=dst,
    bake_anim=True,
    bake_anim_use_all_actions=False,
    bake_anim_use_nla_strips=False,
    object_types={"EMPTY", "MESH", "ARMATURE"},
)

"""Run inside the Blender environment: import exported glTF files, print what Blender made of each as JSON lines.

Usage: ``python blender_export_check.py -- FILE...``. Per file: armatures and their bone counts, the
armature's action and its length in seconds, the skinned meshes with their vertex and vertex-group counts,
how many vertices no group moves, and per vertex group (by joint name) the colours the mesh's base-colour
texture shows at the UVs of the vertices that group weighs most (Blender's own UVs after its importer's
conversion, the image sampled by nearest pixel as Blender stores it, rows from the bottom).
"""

import json
import sys
from collections import Counter

import bpy

bpy.context.preferences.filepaths.use_scripts_auto_execute = False  # no text block or driver of a file runs


def _image_of(obj):
    for slot in obj.material_slots:
        mat = slot.material
        if mat is None or not mat.use_nodes:
            continue
        for node in mat.node_tree.nodes:
            if node.type == "TEX_IMAGE" and node.image is not None:
                return node.image
    return None


def _part_colours(obj) -> dict:
    """``{group name: [[r, g, b, count], ...]}``: texture colours (0-255) at the UVs of each part's vertices."""
    image = _image_of(obj)
    mesh = obj.data
    if image is None or not mesh.uv_layers:
        return {}
    w, h = image.size
    px = list(image.pixels)  # RGBA floats, row 0 at the bottom
    uv = mesh.uv_layers.active.data
    vertex_uv = {}
    for loop in mesh.loops:
        vertex_uv.setdefault(loop.vertex_index, tuple(uv[loop.index].uv))
    names = {g.index: g.name for g in obj.vertex_groups}
    parts: dict = {}
    for v in mesh.vertices:
        if v.index not in vertex_uv or not v.groups:
            continue
        g = max(v.groups, key=lambda e: e.weight)
        if g.weight <= 0:
            continue
        u, t = vertex_uv[v.index]
        x = min(max(int(u % 1.0 * w), 0), w - 1)
        y = min(max(int(t % 1.0 * h), 0), h - 1)
        k = 4 * (y * w + x)
        rgb = tuple(int(round(c * 255)) for c in px[k : k + 3])
        parts.setdefault(names[g.group], Counter())[rgb] += 1
    return {name: [[*rgb, n] for rgb, n in c.most_common()] for name, c in parts.items()}


for path in sys.argv[sys.argv.index("--") + 1 :]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    bpy.ops.import_scene.gltf(filepath=path)
    objs = list(bpy.data.objects)
    arms = [o for o in objs if o.type == "ARMATURE"]
    skinned = [o for o in objs if o.type == "MESH" and any(m.type == "ARMATURE" and m.object for m in o.modifiers)]
    action = arms[0].animation_data.action if arms and arms[0].animation_data else None
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    print(
        json.dumps(
            {
                "path": path,
                "armatures": len(arms),
                "bones": [len(a.data.bones) for a in arms],
                "meshes": sum(o.type == "MESH" for o in objs),
                "skinned_meshes": len(skinned),
                "vertices": [len(o.data.vertices) for o in skinned],
                "unmoved_vertices": [
                    sum(1 for v in o.data.vertices if not any(g.weight > 0 for g in v.groups)) for o in skinned
                ],
                "action": action.name if action else None,
                "frame_range": list(action.frame_range) if action else None,
                "scene_fps": fps,
                "seconds": (action.frame_range[1] - action.frame_range[0]) / fps if action else None,
                "part_colours": [_part_colours(o) for o in skinned],
            }
        ),
        flush=True,
    )

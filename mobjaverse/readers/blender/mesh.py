"""Blender-side mesh extraction: evaluated rest-pose meshes, UVs, skin weights and textures of a rig.

Runs inside the Blender environment (bpy + numpy only). Vertices are in Blender's world frame; the main
process converts axes. The mesh is the depsgraph-evaluated one (modifiers applied) with every armature in
its rest position, so it lines up with the rest frames.
"""

from __future__ import annotations

import bpy
import numpy as np
from extract import MAX_INFLUENCES, MAX_PACKED_BYTES, ExtractError  # noqa: I001  (the worker's sys.path)


def _deforming_armature(obj):
    """The armature object an ARMATURE modifier (or armature parenting) binds ``obj`` to, if any."""
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None and mod.show_viewport:
            return mod.object
    if obj.parent is not None and obj.parent.type == "ARMATURE" and obj.parent_type == "ARMATURE":
        return obj.parent
    return None


def bindings_for_armature(arm, index: dict, prop_index: dict | None = None) -> list[tuple]:
    """(mesh object, mode, joint) for meshes deformed by ``arm`` (mode ``groups``), animated props under it
    (``rigid`` to their own joint) and bone-parented meshes (``rigid`` to the bone)."""
    out = []
    prop_index = prop_index or {}
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        if obj.type != "MESH":
            continue
        if obj.name in prop_index:
            out.append((obj, "rigid", prop_index[obj.name]))
        elif _deforming_armature(obj) is arm:
            out.append((obj, "groups", None))
        elif obj.parent is arm and obj.parent_type == "BONE" and obj.parent_bone in index:
            out.append((obj, "rigid", index[obj.parent_bone]))
    return out


def bindings_for_objects(objs, index: dict) -> list[tuple]:
    return [(o, "rigid", index[o.name]) for o in objs if o.type == "MESH"]


def _images(obj) -> list:
    seen = []
    for slot in obj.material_slots:
        mat = slot.material
        if mat is None or mat.node_tree is None:
            continue
        for node in mat.node_tree.nodes:
            if node.type == "TEX_IMAGE" and node.image is not None and node.image not in seen:
                seen.append(node.image)
    return seen


def _texture(img, budget: list[int]) -> dict:
    """An image as a record: its raw file path (the main process checks it) or its packed bytes."""
    rec = {"name": img.name, "filepath": img.filepath or None, "mime": _mime(img.file_format), "data": None}
    pf = img.packed_file
    if pf is not None and pf.size <= budget[0]:
        rec["data"] = bytes(pf.data)
        budget[0] -= pf.size
    return rec


def _mime(fmt: str) -> str | None:
    return {
        "PNG": "image/png",
        "JPEG": "image/jpeg",
        "WEBP": "image/webp",
        "TARGA": "image/x-tga",
        "BMP": "image/bmp",
        "OPEN_EXR": "image/x-exr",
        "TIFF": "image/tiff",
    }.get(fmt)


def extract_mesh(bindings: list[tuple], joint_names: list[str], limits: dict) -> dict | None:
    """Concatenate the bound meshes into one triangle mesh with skin and textures (None when no mesh is bound).

    Returns:
        dict with ``vertices (N, 3)`` world rest positions, ``faces (F, 3)``, ``uvs (N, 2)`` or None,
        ``skin_joints (N, K)``, ``skin_weights (N, K)``, ``textures`` (list of dicts) and ``objects``.
    """
    if not bindings:
        return None
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    saved = [a.data.pose_position for a in armatures]
    for a in armatures:
        a.data.pose_position = "REST"
    bpy.context.view_layer.update()
    name_to_joint = {n: j for j, n in enumerate(joint_names)}
    verts, faces, uvs, sj, sw, textures, objects = [], [], [], [], [], [], []
    budget, offset, any_uv = [MAX_PACKED_BYTES], 0, False
    try:
        dg = bpy.context.evaluated_depsgraph_get()
        for obj, mode, joint in bindings:
            ev = obj.evaluated_get(dg)
            me = ev.to_mesh()
            try:
                n = len(me.vertices)
                if offset + n > limits["max_vertices"]:
                    raise ExtractError("too_large", f"more than {limits['max_vertices']} vertices")
                co = np.empty(n * 3)
                me.vertices.foreach_get("co", co)
                co = co.reshape(n, 3)
                m = np.array(ev.matrix_world, dtype=np.float64).reshape(4, 4)
                verts.append(co @ m[:3, :3].T + m[:3, 3])
                me.calc_loop_triangles()
                tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
                me.loop_triangles.foreach_get("vertices", tri)
                faces.append(tri.reshape(-1, 3) + offset)
                uv = np.zeros((n, 2))
                if me.uv_layers.active is not None and len(me.loops):
                    loop_uv = np.empty(len(me.loops) * 2)
                    me.uv_layers.active.data.foreach_get("uv", loop_uv)
                    loop_v = np.empty(len(me.loops), dtype=np.int64)
                    me.loops.foreach_get("vertex_index", loop_v)
                    uv[loop_v] = loop_uv.reshape(-1, 2)  # a vertex on a UV seam keeps one of its UVs
                    any_uv = True
                uvs.append(uv)
                jj = np.zeros((n, MAX_INFLUENCES), dtype=np.int32)
                ww = np.zeros((n, MAX_INFLUENCES), dtype=np.float32)
                if mode == "rigid":
                    ww[:, 0] = 1.0
                    jj[:, 0] = joint
                else:
                    group_joint = {g.index: name_to_joint.get(g.name, -1) for g in obj.vertex_groups}
                    for v in me.vertices:
                        infl = [(g.weight, group_joint.get(g.group, -1)) for g in v.groups]
                        infl = sorted((w, j) for w, j in infl if j >= 0 and w > 0)[::-1][:MAX_INFLUENCES]
                        for k, (w, j) in enumerate(infl):
                            jj[v.index, k] = j
                            ww[v.index, k] = w
                sj.append(jj)
                sw.append(ww)
                for img in _images(obj):
                    if img.name not in {t["name"] for t in textures}:
                        textures.append(_texture(img, budget))
                objects.append(obj.name)
                offset += n
            finally:
                ev.to_mesh_clear()
    finally:
        for a, pos in zip(armatures, saved, strict=True):
            a.data.pose_position = pos
        bpy.context.view_layer.update()
    return {
        "vertices": np.concatenate(verts),
        "faces": np.concatenate(faces).astype(np.int32),
        "uvs": np.concatenate(uvs) if any_uv else None,
        "skin_joints": np.concatenate(sj),
        "skin_weights": np.concatenate(sw),
        "textures": textures,
        "objects": objects,
    }

"""The Workbench render worker: a long-lived process run by the Blender environment's python (bpy + numpy).

Started by :class:`mobjaverse.render.workbench.WorkbenchBackend` by file path, never imported by the main
process, and it never opens a .blend or runs any script from an asset: it builds one mesh from arrays.
Protocol, one JSON object per line on stdin/stdout:

- the worker writes ``{"ready": true, "blender": "5.0.1"}`` once ``bpy`` is imported;
- a job ``{"seq": 1, "job": ".../job.npz", "out": "...dir"}``: the ``.npz`` holds ``vertices (M, N, 3)``,
  ``faces (F, 3)``, optional ``uvs (N, 2)`` (origin bottom left) and ``texture (H, W, C)`` uint8,
  ``poses (K, 4, 4)`` (camera-to-world, OpenGL convention, the same as Blender's cameras),
  ``focal_mm``, ``sensor_mm``, ``size``, ``clip (2,)`` near/far and ``color (3,)``; the worker writes
  ``v{k}_f{m}.png`` (RGBA, transparent background) into ``out`` and answers ``{"seq": 1, "ok": true}`` or
  ``{"seq": 1, "ok": false, "message": ...}``;
- ``{"cmd": "quit"}`` or end of input stops it.

Blender prints to file descriptors 1 and 2; they are pointed at stderr's log, and answers go to a private
copy of the original stdout, so nothing Blender prints can break the protocol.
"""

from __future__ import annotations

import json
import os
import sys
import traceback


def _reset(bpy) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _scene(bpy, size: int, color, textured: bool):
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = int(size)
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.view_settings.view_transform = "Standard"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "TEXTURE" if textured else "SINGLE"
    shading.single_color = tuple(float(c) for c in color)
    scene.display.render_aa = "8"
    return scene


def _mesh_object(bpy, vertices, faces, uvs, texture, tmpdir: str):
    import numpy as np

    mesh = bpy.data.meshes.new("clip")
    mesh.from_pydata(vertices.tolist(), [], faces.tolist())
    if uvs is not None:
        layer = mesh.uv_layers.new(name="uv")
        loop_vertex = np.empty(len(mesh.loops), np.int32)
        mesh.loops.foreach_get("vertex_index", loop_vertex)
        layer.data.foreach_set("uv", uvs[loop_vertex].astype(np.float32).ravel())
    obj = bpy.data.objects.new("clip", mesh)
    bpy.context.scene.collection.objects.link(obj)
    if texture is not None:
        h, w, c = texture.shape
        img = bpy.data.images.new("tex", w, h, alpha=c == 4)
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., :c] = texture.astype(np.float32) / 255.0
        img.pixels.foreach_set(np.flipud(rgba).ravel())  # Blender images start at the bottom row
        mat = bpy.data.materials.new("tex")
        mat.use_nodes = True
        node = mat.node_tree.nodes.new("ShaderNodeTexImage")
        node.image = img
        mat.node_tree.nodes.active = node
        bsdf = mat.node_tree.nodes.get("Principled BSDF")
        if bsdf is not None:
            mat.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
        mesh.materials.append(mat)
    return obj, mesh


def render_job(bpy, job: str, out: str) -> None:
    import numpy as np
    from mathutils import Matrix

    d = np.load(job)
    verts, faces = d["vertices"], d["faces"]
    uvs = d["uvs"] if "uvs" in d.files else None
    texture = d["texture"] if "texture" in d.files else None
    _reset(bpy)
    scene = _scene(bpy, int(d["size"]), d["color"], texture is not None and uvs is not None)
    obj, mesh = _mesh_object(bpy, verts[0], faces, uvs, texture, out)
    cam_data = bpy.data.cameras.new("cam")
    cam_data.lens_unit = "MILLIMETERS"
    cam_data.lens = float(d["focal_mm"])
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = float(d["sensor_mm"])
    cam_data.clip_start, cam_data.clip_end = (float(x) for x in d["clip"])
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    for m in range(verts.shape[0]):
        co[:] = verts[m].astype(np.float32).ravel()
        mesh.vertices.foreach_set("co", co)
        mesh.update()
        for k, pose in enumerate(d["poses"]):
            cam.matrix_world = Matrix(pose.tolist())
            scene.render.filepath = os.path.join(out, f"v{k}_f{m}.png")
            bpy.ops.render.render(write_still=True)


def main() -> int:
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # Blender's prints go to the log
    import bpy

    proto.write(json.dumps({"ready": True, "blender": bpy.app.version_string}) + "\n")
    for line in sys.stdin:
        try:
            msg = json.loads(line)
        except ValueError:
            continue
        if msg.get("cmd") == "quit":
            break
        seq = msg.get("seq")
        try:
            render_job(bpy, msg["job"], msg["out"])
            proto.write(json.dumps({"seq": seq, "ok": True}) + "\n")
        except Exception as e:  # one bad job answers an error; the worker lives on
            traceback.print_exc()
            proto.write(json.dumps({"seq": seq, "ok": False, "message": f"{type(e).__name__}: {e}"}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

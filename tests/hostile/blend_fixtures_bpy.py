"""Run by the Blender environment's python: ``python blend_fixtures_bpy.py OUT`` writes linked .blend files.

``OUT/libs/lib.blend`` (an object to link) lies outside ``OUT/in``; ``in/scene.blend`` and ``in/scene_z.blend``
(zstd) link it by a relative path (``//../libs/lib.blend``); ``ok/scene.blend`` links ``ok/lib.blend`` beside
it; ``in/via.blend`` links ``in/mid.blend``, which links the outside library.
"""

import os
import sys

import bpy


def library(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ob = bpy.data.objects.new("LibObj", bpy.data.meshes.new("LibMesh"))
    bpy.context.scene.collection.objects.link(ob)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=False)


def linker(lib, out, compress=False, name="LibObj"):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(lib, link=True, relative=True) as (src, dst):
        dst.objects = [name]
    for ob in dst.objects:
        bpy.context.scene.collection.objects.link(ob)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=out, compress=compress, relative_remap=True)


def middle(lib, out):
    """A file with a local object whose mesh is linked from ``lib``."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(lib, link=True, relative=True) as (src, dst):
        dst.meshes = ["LibMesh"]
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("MidObj", dst.meshes[0]))
    bpy.ops.wm.save_as_mainfile(filepath=out, compress=False, relative_remap=True)


root = sys.argv[-1]
j = os.path.join
library(j(root, "libs", "lib.blend"))
linker(j(root, "libs", "lib.blend"), j(root, "in", "scene.blend"))
linker(j(root, "libs", "lib.blend"), j(root, "in", "scene_z.blend"), compress=True)
library(j(root, "ok", "lib.blend"))
linker(j(root, "ok", "lib.blend"), j(root, "ok", "scene.blend"))
linker(j(root, "ok", "lib.blend"), j(root, "ok", "scene_z.blend"), compress=True)
middle(j(root, "libs", "lib.blend"), j(root, "in", "mid.blend"))
linker(j(root, "in", "mid.blend"), j(root, "in", "via.blend"), name="MidObj")
print("libraries of via.blend:", [lib.filepath for lib in bpy.data.libraries])

"""The Blender path opens nothing outside the input: references are checked before Blender's importers see
the file (glTF/GLB URIs, .blend libraries: see also test_blend_file.py), and what Blender linked in on its own
refuses the file after."""

from __future__ import annotations

from pathlib import Path

import pytest

from mobjaverse.readers.base import DEFAULT_LIMITS, IngestError
from mobjaverse.readers.blender.convert import convert
from mobjaverse.readers.references import check_references, outside

from .corpus import CASES, write_canary

ESCAPES = [c for c in CASES if c.name.startswith("gltf_buffer_uri_") or c.name == "gltf_image_uri_outside"]


@pytest.mark.parametrize("case", ESCAPES, ids=[c.name for c in ESCAPES])
def test_gltf_references_checked_before_blender(tmp_path, case):
    write_canary(tmp_path)
    folder = tmp_path / case.name
    folder.mkdir()
    path = case.make(folder)
    with pytest.raises(IngestError) as e:
        check_references(path)
    assert e.value.reason == "uri_escape" and str(path) in str(e.value)


def test_blender_engine_refuses_an_escaping_gltf_before_import(tmp_path):
    from mobjaverse.readers.blender import BlenderPool
    from tests.readers.blender_helpers import BLENDER

    if BLENDER is None:
        pytest.skip("no Blender environment")
    write_canary(tmp_path)
    folder = tmp_path / "case"
    folder.mkdir()
    path = next(c for c in CASES if c.name == "gltf_buffer_uri_absolute").make(folder)
    with BlenderPool(workers=1, log_dir=tmp_path / "logs") as pool:
        with pytest.raises(IngestError) as e:
            pool.ingest_one(0, path, 30.0, DEFAULT_LIMITS)
    assert e.value.reason == "uri_escape"


def test_linked_libraries_outside_the_folder_refuse_the_file(tmp_path):
    folder = tmp_path / "in"
    (folder / "libs").mkdir(parents=True)
    assert outside(["//libs/chars.blend", str(folder / "libs" / "x.blend")], folder) == []
    bad = ["//../secret.blend", "/etc/passwd.blend"]
    assert outside(bad, folder) == bad
    # after load (what Blender reports having linked): one outside the folder that exists refuses the file,
    # with a backslash too (Blender makes it a separator); one that does not exist gave Blender nothing to open
    (tmp_path / "secret.blend").write_bytes(b"BLENDER-v300")
    for libs in (["//../secret.blend"], ["//..\\secret.blend"]):
        meta = {"libraries": libs, "rigs": [], "scene_fps": 24.0, "warnings": []}
        with pytest.raises(IngestError) as e:
            convert({}, meta, folder / "scene.blend", "0" * 64, 30.0)
        assert e.value.reason == "uri_escape" and "secret.blend" in e.value.message
        assert Path(folder / "scene.blend").name in str(e.value)
    meta = {"libraries": ["//../gone.blend"], "rigs": [], "scene_fps": 24.0, "warnings": []}
    with pytest.raises(IngestError) as e:
        convert({}, meta, folder / "scene.blend", "0" * 64, 30.0)
    assert e.value.reason == "no_animation"


PROBE = """
import os, sys
sys.path.insert(0, sys.argv[1])
import bpy
from bpy_extras import image_utils
import fbx_compat
base, outside, inside = sys.argv[2:5]
fbx_compat.patch_image_loading(base)
img = image_utils.load_image(outside, dirname=base, place_holder=True, recursive=True)
print("OUTSIDE", img.name, img.size[0], img.filepath == "")
img = image_utils.load_image(os.path.basename(inside), dirname=base, place_holder=True)
print("INSIDE", img.name, img.size[0], img.size[1])
"""


def test_fbx_texture_paths_outside_the_folder_are_never_opened(tmp_path):
    """A FIFO outside the folder stands for the outside file: opening it would block the import for good."""
    import os
    import subprocess

    from tests.readers.blender_helpers import BLENDER

    if BLENDER is None:
        pytest.skip("no Blender environment")
    import numpy as np
    from PIL import Image

    base = tmp_path / "in"
    base.mkdir()
    Image.fromarray(np.full((4, 3, 3), 200, np.uint8)).save(base / "skin.png")
    fifo = tmp_path / "outside.png"
    os.mkfifo(fifo)
    worker_dir = Path(__file__).resolve().parents[2] / "mobjaverse" / "readers" / "blender"
    p = subprocess.run(
        [str(BLENDER), "-c", PROBE, str(worker_dir), str(base), str(fifo), str(base / "skin.png")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    lines = {ln.split()[0]: ln.split()[1:] for ln in p.stdout.splitlines() if ln.startswith(("OUTSIDE", "INSIDE"))}
    assert lines["OUTSIDE"][-1] == "True" and lines["INSIDE"][1:] == ["3", "4"]


@pytest.mark.parametrize(
    "mtllib,texture,escapes",
    [
        ("a.mtl", "skin.png", False),
        ("../a.mtl", "skin.png", True),
        ("a.mtl", "/etc/hostname", True),
        ("a.mtl", "..\\\\x.png", True),
    ],
)
def test_obj_material_libraries_and_textures_stay_inside(tmp_path, mtllib, texture, escapes):
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "m.obj").write_text(f"mtllib {mtllib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl m\nf 1 2 3\n")
    mtl = (folder / mtllib).resolve()
    mtl.write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {texture}\n")
    if escapes:
        with pytest.raises(IngestError) as e:
            check_references(folder / "m.obj")
        assert e.value.reason == "uri_escape"
    else:
        check_references(folder / "m.obj")

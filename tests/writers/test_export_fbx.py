"""``mobjaverse export --format fbx``: armature, skinned mesh and one take, read back by ufbx within 1e-4."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mobjaverse.cli import main
from mobjaverse.rig import unstandardise
from mobjaverse.shards import ShardReader
from mobjaverse.writers.export import clip_asset
from tests.readers.blender_helpers import BLENDER
from tests.readers.ufbx_reference import evaluate

pytestmark = [
    pytest.mark.blender,
    pytest.mark.skipif(BLENDER is None, reason="the Blender environment (.venv-blender) is absent"),
]
pytest.importorskip("ufbx", reason="ufbx is not installed (pip install '.[fbx-reference]')")

#: Mesh, skin and take facts of an FBX file, read by ufbx in a child (its binding's objects upset the collector).
FACTS = r"""
import gc, json, os, sys
gc.disable()
import ufbx
scene = ufbx.load_file(sys.argv[1])
meshes = list(scene.meshes)
out = {"meshes": len(meshes), "vertices": [m.num_vertices for m in meshes],
       "clusters": [sum(len(list(d.clusters)) for d in list(m.skin_deformers)) for m in meshes],
       "bones": sum(1 for n in list(scene.nodes) if n.bone is not None),
       "stacks": [[s.name, s.time_begin, s.time_end] for s in list(scene.anim_stacks)],
       "fps": scene.settings.frames_per_second}
sys.stdout.write(json.dumps(out) + "\n"); sys.stdout.flush()
os._exit(0)
"""


def _facts(path) -> dict:
    r = subprocess.run([sys.executable, "-c", FACTS, str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_fbx_export_reads_back_within_1e4(curated_small, tmp_path):
    reader = ShardReader(curated_small)
    stored = reader.clip(0)
    assert main(["export", str(curated_small), stored.clip_id, "--format", "fbx", "--out", str(tmp_path / "c")]) == 0
    path = tmp_path / "c.fbx"
    clip = unstandardise(stored)  # the default units: the source's placement, in metres
    asset = clip_asset(curated_small, clip)
    t = np.arange(clip.motion.num_frames) / clip.motion.fps
    names = list(clip.skeleton.joint_names or [f"joint{i}" for i in range(clip.skeleton.num_joints)])
    ((pos, known, facts),) = evaluate(path, [(clip.clip_name, names, t)])
    assert known.all()
    extent = clip.skeleton.extent()
    np.testing.assert_allclose(pos, clip.world()[1], atol=1e-4 * extent)
    got = _facts(path)
    assert got["meshes"] == 1 and got["vertices"] == [len(asset.mesh.vertices)]
    assert got["clusters"][0] >= 1 and got["bones"] == clip.skeleton.num_joints
    assert [s[0] for s in got["stacks"]] == [clip.clip_name]
    assert got["fps"] == pytest.approx(clip.motion.fps)
    begin, end = got["stacks"][0][1:]
    assert end - begin == pytest.approx((clip.motion.num_frames - 1) / clip.motion.fps, abs=1e-6)
    # the project's own FBX reader reads it back too: one clip, the same joints, the same motion
    from mobjaverse.readers.fbx import read_fbx

    back = read_fbx(path, fps=clip.motion.fps, sample_times=t)
    assert len(back.clips) == 1 and back.clips[0].clip_name.split("|")[-1] == clip.clip_name  # <armature>|<take>
    bc = back.clips[0]
    where = {n: i for i, n in enumerate(bc.skeleton.joint_names)}
    assert set(names) <= set(where)
    p_back = bc.world()[1][:, [where[n] for n in names]]
    np.testing.assert_allclose(p_back, clip.world()[1], atol=1e-4 * extent)
    assert back.assets[0].mesh is not None and len(back.assets[0].mesh.vertices) == len(asset.mesh.vertices)


def test_fbx_export_errors_are_one_line(curated_small, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MOBJAVERSE_BLENDER_PYTHON", str(tmp_path / "no-python"))
    from mobjaverse.readers.blender import pool

    monkeypatch.setattr(pool, "blender_python", lambda: None)
    rc = main(["export", str(curated_small), "0", "--format", "fbx", "--out", str(tmp_path / "x.fbx")])
    err = capsys.readouterr().err
    assert rc == 2 and "Blender" in err and len(err.strip().splitlines()) == 1
    assert main(["export", str(curated_small), "0", "--format", "fbx", "--units", "cm", "--out", "y.fbx"]) == 2
    assert "bvh only" in capsys.readouterr().err

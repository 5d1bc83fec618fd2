"""Untrusted input on the Blender path: Python embedded in a .blend never runs, and a worker that crashes,
hangs or runs out of memory costs that one asset, not the run."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from mobjaverse.readers import read_file
from mobjaverse.readers.base import IngestError
from mobjaverse.readers.blender import BlenderPool
from mobjaverse.readers.blender.convert import load_output
from tests.conftest import asset
from tests.readers.blender_helpers import BLENDER, build_scenes, ingest

TRUSTING_LOAD = """
import sys, bpy
bpy.context.preferences.filepaths.use_scripts_auto_execute = True
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1], use_scripts=True)
bpy.context.scene.frame_set(5)
bpy.context.view_layer.update()
"""


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    return build_scenes(tmp_path_factory.mktemp("hostile"))


@pytest.mark.blender
def test_hostile_blend_runs_no_code(scenes, tmp_path):
    text_marker, driver_marker = scenes["text_marker"], scenes["driver_marker"]
    with BlenderPool(workers=1, log_dir=tmp_path / "logs") as pool:
        result = ingest(pool, scenes["hostile"], fps=24.0)
    assert not text_marker.exists(), "a registered text block ran on load"
    assert not driver_marker.exists(), "a Python driver expression ran"
    # the armature still ingests, with its animation
    (a,) = result.assets
    assert a.skeleton.joint_names == ("Rig_b0", "Rig_b1")
    (clip,) = result.clips
    assert clip.clip_name == "RigAction" and clip.motion.num_frames == 11  # frames 1..11 at 24 fps
    assert np.degrees(2 * np.arccos(min(1.0, abs(clip.motion.rotations[-1, 1, 0])))) == pytest.approx(57.3, abs=0.1)
    # Positive control: the same file, opened by a Blender that trusts it, does write both markers.
    proc = subprocess.run(
        [str(BLENDER), "-c", TRUSTING_LOAD, str(scenes["hostile"])], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert text_marker.exists() and driver_marker.exists()


def _hook(tmp_path, name: str, action: str):
    p = tmp_path / f"{name}.fbx"
    p.write_bytes(b"MOBJAVERSE-TEST-HOOK:" + action.encode())
    return p


@pytest.mark.blender
@pytest.mark.skipif(BLENDER is None, reason="no Blender environment (make install-blender)")
def test_crash_hang_and_oom_cost_one_asset_each(tmp_path):
    good = asset("fbx/blender_279_sausage_7400_binary.fbx")
    paths = [
        _hook(tmp_path, "crash", "exit"),
        good,
        _hook(tmp_path, "hang", "hang"),
        good,
        _hook(tmp_path, "oom", "oom"),
        good,
        _hook(tmp_path, "segv", "segfault"),
        good,
    ]
    with BlenderPool(workers=1, timeout_s=4, memory_mb=512, log_dir=tmp_path / "logs", test_hooks=True) as pool:
        out = list(pool.imap(paths))
        starts = len(pool.startup_times)
    assert len(out) == len(paths)
    by_name: dict[str, list] = {}
    for p, r in out:
        by_name.setdefault(p.stem, []).append(r)
    assert all(len(r.clips) == 3 for r in by_name[good.stem]), by_name[good.stem]
    assert len(by_name[good.stem]) == 4
    expected = {"crash": "worker_crashed", "hang": "timeout", "oom": "out_of_memory", "segv": "worker_crashed"}
    for name, reason in expected.items():
        (err,) = by_name[name]
        assert isinstance(err, IngestError) and err.reason == reason, (name, err)
        assert err.path.endswith(f"{name}.fbx")
        # Blender's log of that asset is kept and named by the error
        assert "test hook" in open(err.log_path).read()
    assert starts >= 4  # every failure replaced the worker


def test_missing_blender_environment_names_the_install_target(tmp_path):
    with pytest.raises(IngestError) as e:
        BlenderPool(python=tmp_path / "no-such-python")
    assert e.value.reason == "missing_dependency" and "make install-blender" in e.value.message


def test_worker_output_is_checked_before_it_is_trusted(tmp_path):
    bad = tmp_path / "out.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(IngestError) as e:
        load_output(bad)
    assert e.value.reason == "bad_worker_output"
    # a well-formed archive that promises a clip it does not hold
    np.savez(
        bad,
        meta=np.array('{"rigs": [{"clips": [{"name": "x"}]}], "scene_fps": 24}'),
        rig0_rest=np.eye(4)[None],
        rig0_parents=np.array([-1]),
    )
    with pytest.raises(IngestError) as e:
        load_output(bad)
    assert e.value.reason == "bad_worker_output" and "rig0_clip0_world" in e.value.message
    # pickled objects are refused, not unpickled
    np.savez(bad, meta=np.array([{"rigs": []}], dtype=object))
    with pytest.raises(IngestError) as e:
        load_output(bad)
    assert e.value.reason == "bad_worker_output"


@pytest.mark.blender
@pytest.mark.skipif(BLENDER is None, reason="no Blender environment (make install-blender)")
def test_read_file_dispatches_fbx_to_blender():
    """With ``engine="blender"`` (FBX is read natively by default, docs/readers-fbx.md)."""
    result = read_file(asset("fbx/maya_game_sausage_7500_binary_wiggle.fbx"), fps=30.0, engine="blender")
    (a,) = result.assets
    assert a.provenance.source_format == "fbx" and result.clips[0].motion.num_frames == 24
    assert "blender" in a.meta

"""Blender path timing: NLA strips keep start, scale and repeat; object animation under an armature (a prop
parented to a bone, the armature object animated as a whole) is extracted. Each case is made by Blender
itself and checked against Blender's own evaluated pose of the file as it plays."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse.quat import Z_UP_TO_Y_UP
from tests.conftest import asset
from tests.readers.blender_helpers import blender_pose, ingest, needs_blender

pytestmark = needs_blender


def _against_blender(clip, ref: dict, names) -> float:
    """Largest distance between our world joint positions and Blender's, over the extent, frame by frame."""
    frames = clip.meta["source_frame_start"] + np.arange(clip.motion.num_frames)  # sampled at the scene rate
    _, p = clip.world()
    rows = [ref["frames"].index(int(round(f))) for f in frames]
    js = [clip.skeleton.joint_names.index(n) for n in names]
    theirs = np.array([[ref["positions"][n][r] for n in names] for r in rows]) @ Z_UP_TO_Y_UP.T
    size = max(float(np.ptp(theirs.reshape(-1, 3), axis=0).max()), 1e-9)
    return float(np.abs(p[:, js] - theirs).max()) / size


@pytest.mark.parametrize("ext", [".blend", ".fbx"])
def test_nla_strip_keeps_start_scale_and_repeat(pool, scenes, tmp_path, ext):
    """The .blend plays the strip; the .fbx is Blender's export of it (the exporter bakes the strip)."""
    ref = blender_pose(scenes["nla_timing"], tmp_path / "ref.json")
    result = ingest(pool, scenes["nla_timing"].with_suffix(ext), fps=24.0)
    (clip,) = result.clips
    if ext == ".blend":
        strip = clip.meta["nla_strip"]
        assert (strip["frame_start"], strip["scale"], strip["repeat"]) == (21.0, 2.0, 2.0)
    # 10 action frames, scaled by 2 and played twice: 40 scene frames from frame 21
    assert clip.meta["source_frame_start"] == 21.0 and clip.motion.num_frames == 41
    assert _against_blender(clip, ref, ["Rig_b0", "Rig_b1"]) < 1e-5
    # the bone swings twice, each time over 20 frames: 0 at the start, back to 0 at the repeat, 1 rad at the end
    angle = 2 * np.arccos(np.clip(np.abs(clip.motion.rotations[:, 1, 0]), 0, 1))
    assert angle[[0, 20, 40]] == pytest.approx([0.0, 0.0, 1.0], abs=1e-5)
    assert angle[19] > 0.99 and angle[10] == pytest.approx(angle[30], abs=1e-6)


@pytest.mark.parametrize("ext", [".blend", ".fbx"])
def test_prop_under_bone_and_armature_object_motion(pool, scenes, tmp_path, ext):
    """The .fbx is Blender's export; Blender's FBX importer skips the animation of meshes under an armature,
    which the Blender path keeps for meshes parented to a bone (``fbx_compat.patch_fbx_bone_props``)."""
    ref = blender_pose(scenes["props"], tmp_path / "ref.json")
    result = ingest(pool, scenes["props"].with_suffix(ext), fps=24.0)
    (a,) = result.assets
    assert a.skeleton.joint_names == ("Rig_b0", "Rig_b1", "Prop")
    assert a.skeleton.parents.tolist() == [-1, 0, 1]
    assert not any("not extracted" in w for w in result.warnings)
    (clip,) = result.clips
    assert clip.motion.num_frames == 11
    assert _against_blender(clip, ref, ["Rig_b0", "Rig_b1", "Prop"]) < 1e-5
    # the armature object's own motion is in the root: it travels 3 units along Blender's Y (our -Z)
    _, p = clip.world()
    assert p[-1, 0] - p[0, 0] == pytest.approx([0.0, 0.0, -3.0], abs=1e-5)
    # the prop is bound rigidly to its own joint
    assert set(np.unique(a.skin.joints[a.skin.weights > 0])) >= {2}


def test_shared_prop_parented_to_bone(pool, tmp_path):
    path = asset("blend/00_parented_to_bone_and_animated.blend")
    ref = blender_pose(path, tmp_path / "ref.json")
    result = ingest(pool, path, fps=24.0)
    (clip,) = result.clips
    assert "Cube" in clip.skeleton.joint_names
    names = [n for n in clip.skeleton.joint_names if n in ref["positions"]]
    assert _against_blender(clip, ref, names) < 1e-5

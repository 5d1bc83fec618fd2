"""The Blender path against ground truth: FBX vs exported .obj, glTF through Blender vs the native reader,
and how skeleton-only, mesh-only, multi-armature and object-animated files are handled."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse import kinematics
from mobjaverse.readers.base import IngestError
from tests.conftest import asset
from tests.readers.blender_helpers import ingest, needs_blender

pytestmark = needs_blender


def _obj_vertices(path) -> np.ndarray:
    return np.array([[float(x) for x in line.split()[1:4]] for line in open(path) if line.startswith("v ")])


# (fbx, take substring or None, obj, frame, obj units per metre). Maya exports its OBJs in centimetres
# (the files say so in their header), Blender 2.79 in metres; both are Y up, as we are. The frame is the
# number in the file name at the file's own rate (24 fps), counted from time 0, as ufbx's tests use them.
OBJ_CASES = [
    ("maya_kenney_character_7700_binary.fbx", None, "maya_kenney_character_4.obj", 4, 100.0),
    ("maya_kenney_character_7700_binary.fbx", None, "maya_kenney_character_9.obj", 9, 100.0),
    ("blender_279_sausage_7400_binary.fbx", "Wiggle", "blender_279_sausage_wiggle_20.obj", 20, 1.0),
    ("maya_game_sausage_7500_binary_wiggle.fbx", None, "maya_game_sausage_wiggle_10.obj", 10, 100.0),
    ("maya_game_sausage_7500_binary_wiggle.fbx", None, "maya_game_sausage_wiggle_18.obj", 18, 100.0),
]


@pytest.mark.parametrize("fbx,take,obj,frame,units", OBJ_CASES, ids=[c[2] for c in OBJ_CASES])
def test_fbx_skinned_by_us_matches_exported_obj(pool, fbx, take, obj, frame, units):
    src, ref_path = asset(f"fbx/{fbx}"), asset(f"fbx/{obj}")
    result = ingest(pool, src, fps=24.0)
    assert not isinstance(result, Exception), result
    (a,) = result.assets
    clip = next(c for c in result.clips if take is None or take in c.clip_name)
    assert clip.provenance.source_fps == 24.0
    # Our frame k is source frame start + k (sampled at the source rate). The Wiggle take ends at frame 19
    # and ufbx evaluates frame 20 past the end, where FBX curves hold their last key: clamp the same way.
    k = min(frame - int(round(clip.meta["source_frame_start"])), clip.motion.num_frames - 1)
    gq, gp = clip.world()
    mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gq[k], gp[k])
    ours = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats) * units
    ref = _obj_vertices(ref_path)
    # Blender keeps the FBX control points in file order and the exporters wrote them in that order, so
    # vertices correspond one to one (a stricter check than nearest-neighbour or Chamfer distance).
    assert ours.shape == ref.shape
    size = np.ptp(ref, axis=0).max()
    err = np.abs(ours - ref).max() / size
    assert err < 1e-3, f"{obj}: max vertex error {err:.2e} of the mesh's size"
    # and the frame matters: the rest mesh is far from the posed one
    assert np.abs(a.mesh.vertices * units - ref).max() / size > 1e-2


def test_old_fbx_version_fails_clearly(pool):
    err = ingest(pool, asset("fbx/max7_skin_5000_binary.fbx"))
    assert isinstance(err, IngestError)
    assert err.reason == "unsupported_format" and "3000" in err.message


@pytest.mark.parametrize("name", ["Fox.glb", "greenman.glb"])
def test_gltf_through_blender_matches_native_reader(pool, name):
    gltf = pytest.importorskip("mobjaverse.readers.gltf")
    path = asset(f"gltf/{name}")
    native = gltf.read_gltf(path, fps=24.0)
    ours = ingest(pool, path, fps=24.0)
    assert not isinstance(ours, Exception), ours
    sn, sb = native.assets[0].skeleton, ours.assets[0].skeleton
    # Blender re-orients bones (its bone Y axis runs to the child), so joints are matched by name and only
    # head positions are compared.
    assert set(sn.joint_names) == set(sb.joint_names)
    i_n = [sn.joint_names.index(n) for n in sb.joint_names]
    size = sn.extent()
    assert np.abs(sn.rest_positions[i_n] - sb.rest_positions).max() / size < 1e-4
    assert {c.clip_name for c in native.clips} == {c.clip_name for c in ours.clips}
    for cb in ours.clips:
        cn = next(c for c in native.clips if c.clip_name == cb.clip_name)
        assert cn.motion.num_frames == cb.motion.num_frames
        _, pn = cn.world()
        _, pb = cb.world()
        # at every frame, on keys and between them (LINEAR rotations slerped as glTF specifies)
        err = np.abs(pn[:, i_n] - pb).max() / size
        assert err < 1e-4, f"{cb.clip_name}: joint positions differ by {err:.2e} of the skeleton's size"


@pytest.mark.parametrize("name", ["gltf/Fox.glb", "fbx/maya_kenney_character_7700_binary.fbx", "bvh/01_01.bvh"])
def test_motion_is_blender_pose_basis(pool, name):
    """(r, o) from the evaluated pose equal Blender's matrix_basis (r: its rotation, o: its translation)."""
    result = ingest(pool, asset(name))
    assert result.clips
    for c in result.clips:
        assert c.meta["basis_rotation_dev_rad"] < 1e-5
        assert c.meta["basis_offset_dev"] < 1e-5


def test_fox_mesh_skin_and_packed_texture(pool):
    result = ingest(pool, asset("gltf/Fox.glb"))
    a = result.assets[0]
    assert a.mesh.vertices.shape == (1728, 3) and a.mesh.uvs is not None
    assert a.skin.joint_weight.sum() == pytest.approx(1728, rel=1e-4)
    (tex,) = a.mesh.textures
    assert tex.data[:8] == b"\x89PNG\r\n\x1a\n" and tex.mime == "image/png"
    # Y up: the fox stands on the ground, its height along +Y
    lo, hi = a.mesh.vertices.min(0), a.mesh.vertices.max(0)
    assert lo[1] > -1.0 and hi[1] > 40.0


@pytest.mark.parametrize("name", ["maya_character_7500_binary.fbx", "maya_human_ik_7400_binary.fbx"])
def test_skeleton_only_fbx_is_no_animation(pool, name):
    """A bare skeleton (no mesh, no curves; human_ik's take imports as an action without keys) has no motion."""
    err = ingest(pool, asset(f"fbx/{name}"))
    assert isinstance(err, IngestError) and err.reason == "no_animation"
    assert "62 joints" in err.message and name in str(err)


def test_ascii_fbx_is_unsupported_by_blender(pool):
    err = ingest(pool, asset("fbx/maya_character_6100_ascii.fbx"))
    assert isinstance(err, IngestError) and err.reason == "unsupported_format" and "ASCII" in err.message


def test_rigged_but_unanimated_keeps_the_asset(pool):
    result = ingest(pool, asset("fbx/blender_293_half_skinned_7400_binary.fbx"))
    (a,) = result.assets
    assert not result.clips and a.skin is not None
    assert any("not animated" in w for w in result.warnings)


def test_several_armatures_are_several_assets(pool, scenes):
    result = ingest(pool, asset("blend/parent_is_skined.blend"))
    assert [a.asset_id[-3:] for a in result.assets] == ["-s0", "-s1"]
    assert all(a.skin is not None and a.skin.joint_weight.sum() > 0 for a in result.assets)
    # two animated armatures: one clip per armature, on its own asset
    result = ingest(pool, scenes["two_rigs"])
    assert [a.skeleton.num_joints for a in result.assets] == [2, 3]
    assert [(c.asset_id, c.clip_name) for c in result.clips] == [
        (result.assets[0].asset_id, "LeftAction"),
        (result.assets[1].asset_id, "RightAction"),
    ]
    right = result.clips[1]
    q, p = right.world()
    # the last bone of Right rotates by -0.5 rad about Blender's X over 20 frames (24 fps -> 26 at 30 fps)
    assert right.motion.num_frames == 26
    assert np.degrees(2 * np.arccos(min(1.0, abs(right.motion.rotations[-1, 2, 0])))) == pytest.approx(28.65, abs=0.1)
    assert np.allclose(p[:, 0], p[0, 0], atol=1e-6)  # the root bone stays put


def test_mesh_only_and_obj_are_no_skeleton(pool, scenes, tmp_path):
    err = ingest(pool, scenes["mesh_only"])
    assert isinstance(err, IngestError) and err.reason == "no_skeleton"
    obj = tmp_path / "tri.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    err = ingest(pool, obj)
    assert isinstance(err, IngestError) and err.reason == "no_skeleton"


def test_collada_removed_in_blender_5(pool):
    err = ingest(pool, asset("dae/two-skinned-cubes.dae"))
    assert isinstance(err, IngestError) and err.reason == "unsupported_format" and "Collada" in err.message


@pytest.mark.parametrize("name", ["06_parent-inverse-anim.gltf", "07_nla-anim.gltf"])
def test_object_animation_matches_native_reader(pool, name):
    """Rigid hierarchies without an armature become a skeleton of objects (Blender vs native glTF)."""
    gltf = pytest.importorskip("mobjaverse.readers.gltf")
    path = asset(f"blend/{name}")
    ours = ingest(pool, path, fps=24.0)
    native = gltf.read_gltf(path, fps=24.0)
    (a,) = ours.assets
    assert a.meta["rig_kind"] == "objects" and a.skin is not None
    sn = native.assets[0].skeleton
    names = [n for n in a.skeleton.joint_names if n in sn.joint_names]
    assert len(names) == a.skeleton.num_joints  # the virtual scene root is the native reader's "root"
    i_n = [sn.joint_names.index(n) for n in names]
    i_b = [a.skeleton.joint_names.index(n) for n in names]
    size = np.ptp(sn.rest_positions[i_n], axis=0).max()
    assert {c.clip_name for c in ours.clips} == {c.clip_name for c in native.clips}
    for cb in ours.clips:
        cn = next(c for c in native.clips if c.clip_name == cb.clip_name)
        assert cn.motion.num_frames == cb.motion.num_frames
        _, pb = cb.world()
        _, pn = cn.world()
        # 07's CUBICSPLINE curves: Bezier handles set from the file's tangents are its Hermite spline
        assert np.abs(pb[:, i_b] - pn[:, i_n]).max() / size < 1e-4, cb.clip_name


def test_logs_are_kept_per_asset(pool):
    ingest(pool, asset("gltf/SimpleSkin.gltf"))
    logs = [p for p in pool.log_dir.glob("*_SimpleSkin.gltf.log")]
    assert logs and "mobjaverse worker:" in logs[-1].read_text()


def test_fbx_with_light_and_camera_ingests(pool, scenes):
    """Blender 5.0.1's FBX add-on fails on a light (it writes a Cycles property Blender 5 lacks); we still ingest."""
    stock = scenes["light_rig_stock"].read_text()
    assert stock == "imported" or "cast_shadow" in stock, stock  # the work-around is needed on this Blender
    result = ingest(pool, scenes["light_rig"], fps=24.0)
    assert not isinstance(result, Exception), result
    # the armature is the only rig: the animated light and the camera are not motion
    (a,) = result.assets
    assert a.meta["rig_kind"] == "armature" and a.skeleton.num_joints == 2
    (clip,) = result.clips
    # Rig_b1 turns by 1 rad about Blender's X from frame 1 to 11 (24 fps): 11 frames at 24 fps
    assert clip.motion.num_frames == 11
    angle = 2 * np.arccos(np.clip(np.abs(clip.motion.rotations[:, 1, 0]), 0, 1))
    assert angle[0] == pytest.approx(0.0, abs=1e-5) and angle[-1] == pytest.approx(1.0, abs=1e-5)

"""The Blender path against the native readers and against ufbx, frame by frame (issue: Blender exactness).

Every shared glTF/GLB and BVH file goes through both engines at the default 30 fps grid (whose samples fall
between the files' keys, where interpolation matters): same clip ids, names and frame counts, and world
joint positions within 1e-4 of the skeleton's extent at every frame. Every shared binary FBX that Blender
animates is compared with ufbx (an FBX evaluator independent of Blender) at the same times. One pool serves
the module; each file is ingested once per frame rate.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mobjaverse.readers import read_file
from mobjaverse.readers.blender import BlenderPool
from tests.conftest import ASSETS
from tests.readers.blender_helpers import needs_blender

pytestmark = needs_blender

TOL = 1e-4
SHARED = [
    "gltf/Fox.glb",
    "gltf/SimpleSkin.gltf",
    "gltf/greenman.glb",
    "gltf/quad_skin.glb",
    "blend/03_skinned_cylinder.gltf",
    "blend/06_parent-inverse-anim.gltf",
    "blend/07_nla-anim.gltf",
    "bvh/01_01.bvh",
]
#: binary FBX files Blender reads with animation (the others: no_animation, or the rig only, see docs/blender.md)
FBX = [
    "maya_kenney_character_7700_binary.fbx",
    "blender_279_sausage_7400_binary.fbx",
    "maya_game_sausage_7500_binary_wiggle.fbx",
]
#: scene nodes the native reader makes joints of and the Blender path does not (a light and a camera, static)
NOT_JOINTS_IN_BLENDER = {"blend/06_parent-inverse-anim.gltf": {"Camera", "Lamp"}}
STILL = "maya_instanced_skin_7700_binary.fbx"  # its take moves mesh instances, no joint


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Every file of this module through one pool: ``{(relative path, fps): ReadResult or error}``."""
    if not ASSETS.is_dir():
        pytest.skip(f"real assets folder {ASSETS} is absent")
    fbx = [ASSETS / "fbx" / f for f in FBX]
    jobs = {30.0: [ASSETS / p for p in SHARED] + fbx + [ASSETS / "fbx" / STILL], 24.0: fbx}
    out = {}
    with BlenderPool(workers=2, timeout_s=300, log_dir=tmp_path_factory.mktemp("blender_logs")) as pool:
        for fps, paths in jobs.items():
            for path, result in pool.imap([p for p in paths if p.is_file()], fps=fps):
                out[(str(path.relative_to(ASSETS)), fps)] = result
    return out


def _cubic_gltf(path) -> bool:
    from mobjaverse.readers.blender.clip_rules import _gltf_json

    doc = _gltf_json(path)
    return any(s.get("interpolation") == "CUBICSPLINE" for a in doc.get("animations") or [] for s in a["samplers"])


def _quat_close(a, b) -> float:
    """Largest component difference between quaternions, whichever sign they carry."""
    return float(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)).max())


def _same_skeleton_columns(rel, cn, cb) -> None:
    """The skeleton and motion columns of the clip table agree (joint order, frames, local motion)."""
    sn, sb = cn.skeleton, cb.skeleton
    if sn.joint_names != sb.joint_names:
        assert not set(sb.joint_names) - set(sn.joint_names)
        assert set(sn.joint_names) - set(sb.joint_names) == NOT_JOINTS_IN_BLENDER.get(rel, set())
        return
    ext = sn.extent()
    assert sn.parents.tolist() == sb.parents.tolist()
    assert (sn.topology_hash, sn.rig_hash) == (sb.topology_hash, sb.rig_hash)
    assert np.abs(sn.rest_positions - sb.rest_positions).max() / ext < TOL
    assert _quat_close(sn.rest_rotations, sb.rest_rotations) < TOL
    assert _quat_close(cn.motion.rotations, cb.motion.rotations) < TOL, cb.clip_name
    assert np.abs(cn.motion.offsets - cb.motion.offsets).max() / ext < TOL, cb.clip_name


def _joint_error(cn, cb) -> np.ndarray:
    """Per frame, the largest world-position difference of the joints both clips name, over the extent."""
    sn, sb = cn.skeleton, cb.skeleton
    names = [n for n in sb.joint_names if n in sn.joint_names]
    assert len(names) >= min(sn.num_joints, sb.num_joints) - 1, (sn.joint_names, sb.joint_names)
    i_n = [sn.joint_names.index(n) for n in names]
    i_b = [sb.joint_names.index(n) for n in names]
    _, pn = cn.world()
    _, pb = cb.world()
    size = max(float(np.ptp(sn.rest_positions[i_n], axis=0).max()), 1e-9)
    return np.abs(pn[:, i_n] - pb[:, i_b]).max(axis=(1, 2)) / size


@pytest.mark.parametrize("rel", SHARED)
def test_blender_engine_matches_native_frame_by_frame(results, rel):
    path = ASSETS / rel
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    ours = results[(rel, 30.0)]
    assert not isinstance(ours, Exception), ours
    native = read_file(path, fps=30.0)
    assert [c.clip_id for c in ours.clips] == [c.clip_id for c in native.clips]
    assert [c.clip_name for c in ours.clips] == [c.clip_name for c in native.clips]
    assert ours.clips[0].provenance.source_fps == pytest.approx(native.clips[0].provenance.source_fps or 24.0)
    worst = 0.0
    for cn, cb in zip(native.clips, ours.clips, strict=True):
        assert cn.motion.num_frames == cb.motion.num_frames, cb.clip_name
        worst = max(worst, float(_joint_error(cn, cb).max()))
        _same_skeleton_columns(rel, cn, cb)
    cubic = rel.endswith((".gltf", ".glb")) and _cubic_gltf(path)
    print(json.dumps({"file": rel, "worst": worst, "cubicspline": cubic}))
    assert worst < TOL, f"{rel}: worst joint error {worst:.2e} of the extent"


@pytest.mark.parametrize("name", FBX)
def test_blender_fbx_matches_ufbx(results, name):
    """At the file's own key times (its 24 fps) and between them (30 fps), within 1e-4 of the extent: the
    curves are read by the file's rules (cubic tangents, auto slopes, Euler angles interpolated), see
    ``fbx_curves.py``."""
    from tests.readers.ufbx_reference import evaluate

    path = ASSETS / "fbx" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    requests, clips = [], []
    for fps in (24.0, 30.0):
        result = results[(f"fbx/{name}", fps)]
        assert not isinstance(result, Exception), result
        assert result.clips
        for c in result.clips:
            times = c.meta["start_time_s"] + np.arange(c.motion.num_frames) / fps
            requests.append((c.clip_name, list(c.skeleton.joint_names), times))
            clips.append((fps, c))
    for (fps, c), (ref, known, facts) in zip(clips, evaluate(path, requests), strict=True):
        assert known.sum() >= c.skeleton.num_joints - int(c.skeleton.num_joints > 1 and not known[0])
        _, p = c.world()
        size = float(np.ptp(ref[0, known], axis=0).max())
        err = np.abs(p[:, known] - ref[:, known]).max(axis=(1, 2)) / size
        assert err.max() < TOL, f"{c.clip_name} at {fps} fps: {err.max():.2e} of the extent ({facts})"
        print(
            json.dumps(
                {
                    "file": name,
                    "clip": c.clip_name,
                    "fps": fps,
                    "worst": float(err.max()),
                    "interpolations": facts["interpolations"],
                }
            )
        )


def test_fbx_whose_take_moves_no_joint(results):
    """``maya_instanced_skin_7700_binary.fbx``: its take animates only the two mesh instances' own transforms.
    Blender's importer drops those curves and gives the rig without clips; ufbx moves no joint either."""
    from tests.readers.ufbx_reference import evaluate

    path = ASSETS / "fbx" / STILL
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    result = results[(f"fbx/{STILL}", 30.0)]
    assert not isinstance(result, Exception), result
    assert not result.clips and any("not animated" in w for w in result.warnings)
    joints = list(result.assets[0].skeleton.joint_names)
    ((pos, known, facts),) = evaluate(path, [("Take 001", joints + ["pCube2"], np.linspace(0.0, 0.8333, 21))])
    assert known.all() and facts["stack"] == "Take 001"
    moved = np.abs(pos - pos[0]).max(axis=(0, 2))
    assert moved[:-1].max() < 1e-9 and moved[-1] > 1e-2  # joints still, the mesh instance moves

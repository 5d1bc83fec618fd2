"""USD reader: real UsdSkel files against pxr's own evaluation and Pixar's baked skinning, plus generated stages."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (the `usd` extra)")
from pxr import Usd, UsdGeom, UsdSkel  # noqa: E402

from mobjaverse import kinematics, quat  # noqa: E402
from mobjaverse.readers import read_file  # noqa: E402
from mobjaverse.readers.base import IngestError, Limits  # noqa: E402
from mobjaverse.readers.usd import SYNTHETIC_ROOT, read_usd  # noqa: E402
from tests.conftest import ASSETS, asset  # noqa: E402

USD_FILES = sorted(p.name for p in (ASSETS / "usd").glob("*.usd*")) if (ASSETS / "usd").is_dir() else []
#: Reasons a real file may legitimately fail with (each must come with a message naming the file).
CLEAR_REASONS = {"no_skeleton", "uri_escape", "parse_error", "too_large", "bad_animation", "bad_hierarchy"}


# ---------------------------------------------------------------------------------------------------- helpers


def to_y_up_metres(stage, points: np.ndarray) -> np.ndarray:
    """Stage coordinates ``(..., 3)`` to Y up metres, written independently of the reader."""
    out = np.asarray(points, np.float64) * UsdGeom.GetStageMetersPerUnit(stage)
    if UsdGeom.GetStageUpAxis(stage) == "Z":
        out = np.stack([out[..., 0], out[..., 2], -out[..., 1]], axis=-1)
    return out


def source_time_codes(stage, clip) -> np.ndarray:
    """The source's integer time codes over the clip's range (the start alone for a rest clip)."""
    start, end = clip.meta["start_time_code"], clip.meta["end_time_code"]
    if clip.meta["usd_animation"] is None or end <= start:
        return np.array([start])
    return np.arange(start, end + 1e-9, 1.0)


def pxr_joint_world_positions(stage, skel_path: str, time_codes) -> tuple[list[str], np.ndarray]:
    """Joint world positions ``(T, J, 3)`` by pxr's own skeleton query and xform cache, in Y up metres."""
    cache = UsdSkel.Cache()
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(prim), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel_path)))
    out = []
    for tc in time_codes:
        world = np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(float(tc)))))
        out.append(world[:, 3, :3])  # Gf matrices are row-vector: the translation is the last row
    return [str(t) for t in query.GetJointOrder()], to_y_up_metres(stage, np.stack(out))


def read_at_source_codes(path: Path):
    """Read ``path`` sampled at the source's own time codes; returns (stage, result, time codes per clip)."""
    stage = Usd.Stage.Open(str(path))
    first = read_usd(path)
    codes = [source_time_codes(stage, c) for c in first.clips]
    tcps = stage.GetTimeCodesPerSecond()
    # One sampling grid serves every skeleton of a file: they share the stage's range.
    secs = (codes[0] - first.clips[0].meta["start_time_code"]) / tcps
    return stage, read_usd(path, sample_times=secs), codes


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


IDENT = "((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,0,1))"


def translate(x, y, z) -> str:
    return f"((1,0,0,0),(0,1,0,0),(0,0,1,0),({x},{y},{z},1))"


# A Z-up centimetre leg: hip at the origin, knee 100 units up Z; the hip turns 90 degrees about X over 1 s.
Z_UP_CM_LEG = f"""#usda 1.0
(
    upAxis = "Z"
    metersPerUnit = 0.01
    startTimeCode = 0
    endTimeCode = 10
    timeCodesPerSecond = 10
)
def SkelRoot "Rig" (prepend apiSchemas = ["SkelBindingAPI"])
{{
    def Skeleton "Skel" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        uniform token[] joints = ["hip", "hip/knee"]
        uniform matrix4d[] bindTransforms = [{IDENT}, {translate(0, 0, 100)}]
        uniform matrix4d[] restTransforms = [{IDENT}, {translate(0, 0, 100)}]
        rel skel:animationSource = </Rig/Skel/Anim>
        def SkelAnimation "Anim"
        {{
            uniform token[] joints = ["hip"]
            float3[] translations = [(0, 0, 0)]
            quatf[] rotations.timeSamples = {{ 0: [(1, 0, 0, 0)], 10: [(0.70710678, 0.70710678, 0, 0)] }}
            half3[] scales = [(1, 1, 1)]
        }}
    }}
    def Mesh "Leg" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-10, 0, 0), (10, 0, 0), (10, 0, 100), (-10, 0, 100)]
        int[] primvars:skel:jointIndices = [0, 0, 1, 1] (
            interpolation = "vertex"
            elementSize = 1
        )
        float[] primvars:skel:jointWeights = [1, 1, 1, 1] (
            interpolation = "vertex"
            elementSize = 1
        )
        rel skel:skeleton = </Rig/Skel>
    }}
}}
"""

# Two root joints (a forest), no animation, and a rigid prim bound by constant interpolation through skel:joints.
FOREST = f"""#usda 1.0
(
    upAxis = "Y"
    metersPerUnit = 1
)
def SkelRoot "Rig" (prepend apiSchemas = ["SkelBindingAPI"])
{{
    def Skeleton "Skel" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        uniform token[] joints = ["a", "b", "b/c"]
        uniform matrix4d[] bindTransforms = [{IDENT}, {translate(1, 0, 0)}, {translate(1, 1, 0)}]
        uniform matrix4d[] restTransforms = [{IDENT}, {translate(1, 0, 0)}, {translate(0, 1, 0)}]
    }}
    def Mesh "Box" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        int[] faceVertexCounts = [3, 3]
        int[] faceVertexIndices = [0, 1, 2, 0, 2, 3]
        point3f[] points = [(1, 1, 0), (2, 1, 0), (2, 2, 0), (1, 2, 0)]
        int[] primvars:skel:jointIndices = [0] (
            interpolation = "constant"
            elementSize = 1
        )
        float[] primvars:skel:jointWeights = [1] (
            interpolation = "constant"
            elementSize = 1
        )
        uniform token[] skel:joints = ["b/c"]
        rel skel:skeleton = </Rig/Skel>
    }}
}}
"""


# ---------------------------------------------------------------------------------------------------- real assets


@pytest.mark.parametrize("name", USD_FILES or ["<no usd assets>"])
def test_every_real_usd_file_ingests_with_pxr_motion_or_fails_clearly(name):
    path = asset(f"usd/{name}")
    try:
        stage, result, codes = read_at_source_codes(path)
    except IngestError as e:
        assert e.reason in CLEAR_REASONS and e.message and e.path == str(path), e
        return
    assert result.assets and len(result.assets) == len(result.clips)
    for clip, tcs in zip(result.clips, codes, strict=True):
        tokens, expected = pxr_joint_world_positions(stage, clip.meta["usd_skeleton"], tcs)
        assert clip.motion.num_frames == len(tcs)
        _, got = clip.world()
        index = [clip.skeleton.joint_names.index(t) for t in tokens]
        tol = 1e-4 * max(clip.skeleton.extent(), float(np.ptp(expected.reshape(-1, 3), axis=0).max()))
        np.testing.assert_allclose(got[:, index], expected, atol=tol, err_msg=f"{name} {clip.clip_name}")
        # parents-first, one root, every USD joint present once
        assert sorted(tokens) == sorted(n for n in clip.skeleton.joint_names if n != SYNTHETIC_ROOT)


def pxr_skinned_world_points(stage, skel_path: str, prim_path: str, time_codes) -> np.ndarray:
    """pxr's own linear blend skinning of one prim ``(T, N, 3)``, placed by the skeleton, in Y up metres."""
    cache = UsdSkel.Cache()
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                if str(binding.GetSkeleton().GetPath()) != skel_path:
                    continue
                query = cache.GetSkelQuery(binding.GetSkeleton())
                skinning = next(q for q in binding.GetSkinningTargets() if str(q.GetPrim().GetPath()) == prim_path)
    out = []
    for tc in time_codes:
        t = Usd.TimeCode(float(tc))
        pts = UsdGeom.Mesh(skinning.GetPrim()).GetPointsAttr().Get(t)
        assert skinning.ComputeSkinnedPoints(query.ComputeSkinningTransforms(t), pts, t)  # in place, skel space
        place = np.asarray(UsdGeom.Xformable(query.GetPrim()).ComputeLocalToWorldTransform(t))
        out.append(np.asarray(pts, np.float64) @ place[:3, :3] + place[3, :3])
    return to_y_up_metres(stage, np.stack(out))


@pytest.mark.parametrize("name", USD_FILES or ["<no usd assets>"])
def test_real_meshes_skinned_by_us_match_pxr_skinning(name):
    path = asset(f"usd/{name}")
    stage, result, codes = read_at_source_codes(path)
    checked = 0
    for a, c, tcs in zip(result.assets, result.clips, codes, strict=True):
        if a.mesh is None or a.meta["skinning_method"] != "classicLinear":
            continue  # skeleton only, or dual-quaternion skinning, which LBS does not reproduce
        gr, gp = c.world()
        mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gr, gp)
        for prim in a.meta["mesh_prims"]:
            want = pxr_skinned_world_points(stage, a.meta["usd_skeleton"], prim["path"], tcs)
            rows = slice(prim["start"], prim["start"] + prim["count"])
            size = float(np.ptp(want.reshape(-1, 3), axis=0).max())
            for f in range(len(tcs)):
                ours = kinematics.linear_blend_skin(
                    a.mesh.vertices[rows], a.skin.joints[rows], a.skin.weights[rows], mats[f]
                )
                np.testing.assert_allclose(
                    ours, want[f], atol=1e-3 * size, err_msg=f"{name} {prim['path']} @ {tcs[f]}"
                )
            checked += 1
    if not checked:
        pytest.skip(f"{name} has no linear-blend-skinned mesh")


def test_lbs_usda_skinned_by_us_matches_pixar_baked():
    src, baked_path = asset("usd/lbs.usda"), asset("usd/lbs.baked.usda")
    stage, result, codes = read_at_source_codes(src)
    a, c = result.assets[0], result.clips[0]
    assert a.meta["skinning_method"] == "classicLinear"
    gr, gp = c.world()
    mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gr, gp)
    ours = np.stack([kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, m) for m in mats])
    baked = Usd.Stage.Open(str(baked_path))
    assert [p["path"] for p in a.meta["mesh_prims"]] == [
        "/Root/Mesh",
        "/Root/MeshWithFaceVaryingNormals",
        "/Root/MeshWithNormals",
    ]
    moved = 0.0
    for prim in a.meta["mesh_prims"]:
        mesh = UsdGeom.Mesh(baked.GetPrimAtPath(prim["path"]))
        rows = slice(prim["start"], prim["start"] + prim["count"])
        for f, tc in enumerate(codes[0]):
            t = Usd.TimeCode(float(tc))
            pts = np.asarray(mesh.GetPointsAttr().Get(t), np.float64)
            l2w = np.asarray(mesh.ComputeLocalToWorldTransform(t))
            want = to_y_up_metres(baked, pts @ l2w[:3, :3] + l2w[3, :3])
            size = float(np.ptp(want, axis=0).max())
            np.testing.assert_allclose(ours[f, rows], want, atol=1e-3 * size, err_msg=f"{prim['path']} @ {tc}")
            moved = max(moved, float(np.abs(want - a.mesh.vertices[rows]).max()) / size)
    assert moved > 0.05, "the baked animation should deform the meshes visibly"


def test_dqs_usda_ingests_and_records_dual_quaternion_skinning():
    # Only lbs.usda is compared with baked points: dqs.usda's result is dual-quaternion skinning, which LBS
    # does not reproduce. Its skeleton motion is still checked by the every-file test above.
    result = read_usd(asset("usd/dqs.usda"))
    assert result.assets[0].meta["skinning_method"] == "dualQuaternion"
    assert any("dual-quaternion" in w for w in result.warnings)


def test_blend_shapes_are_ignored_with_a_warning():
    result = read_usd(asset("usd/blendshape-and-animation-test-001.usda"))
    assert result.assets[0].mesh is not None
    assert any("blend shape" in w for w in result.warnings)


# ---------------------------------------------------------------------------------------------------- generated


def test_z_up_centimetre_stage_comes_out_y_up_in_metres(tmp_path):
    path = write(tmp_path / "leg.usda", Z_UP_CM_LEG)
    result = read_file(path, fps=10)
    a, c = result.assets[0], result.clips[0]
    assert a.meta["up_axis"] == "Z" and a.meta["meters_per_unit"] == pytest.approx(0.01)
    np.testing.assert_allclose(a.skeleton.rest_positions, [[0, 0, 0], [0, 1, 0]], atol=1e-6)
    np.testing.assert_allclose(a.mesh.vertices, [[-0.1, 0, 0], [0.1, 0, 0], [0.1, 1, 0], [-0.1, 1, 0]], atol=1e-6)
    assert c.motion.num_frames == 11 and c.provenance.source_fps == 10
    gr, gp = c.world()
    # The hip's (w, x, y, z) = (cos 45, sin 45, 0, 0) turns +90 degrees about X: the knee swings from +Y to +Z.
    np.testing.assert_allclose(gp[-1, 1], [0, 0, 1], atol=1e-5)
    # In Y up world terms the hip turned +90 degrees about X between its rest and posed frames.
    turned = quat.mul(gr[-1, 0], quat.conj(a.skeleton.rest_rotations[0]))
    np.testing.assert_allclose(quat.canonical(turned), [np.sqrt(0.5), np.sqrt(0.5), 0, 0], atol=1e-5)
    np.testing.assert_allclose(gp[5, 1], [0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-5)
    mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gr[-1], gp[-1])
    posed = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats)
    np.testing.assert_allclose(posed, [[-0.1, 0, 0], [0.1, 0, 0], [0.1, 0, 1], [-0.1, 0, 1]], atol=1e-5)


def test_forest_gets_one_root_and_constant_skel_joints_binding_is_remapped(tmp_path):
    result = read_usd(write(tmp_path / "forest.usda", FOREST))
    a, c = result.assets[0], result.clips[0]
    assert a.skeleton.joint_names == (SYNTHETIC_ROOT, "a", "b", "b/c")
    np.testing.assert_array_equal(a.skeleton.parents, [-1, 0, 0, 2])
    assert c.motion.num_frames == 1 and any("single-frame rest clip" in w for w in result.warnings)
    np.testing.assert_array_equal(a.skin.joints[:, 0], [3, 3, 3, 3])
    np.testing.assert_allclose(a.skin.joint_weight, [0, 0, 0, 4])
    _, gp = c.world()
    np.testing.assert_allclose(gp[0], [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-6)
    assert len(a.mesh.faces) == 2


def test_mesh_only_stage_fails_with_no_skeleton(tmp_path):
    path = write(
        tmp_path / "mesh.usda",
        """#usda 1.0
def Mesh "M"
{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
}
""",
    )
    with pytest.raises(IngestError) as e:
        read_usd(path)
    assert e.value.reason == "no_skeleton" and "1 meshes" in e.value.message


@pytest.mark.parametrize(
    "header, prim_meta",
    [
        ("subLayers = [@../outside.usda@]", ""),
        ("", "prepend references = @../outside.usda@"),
        ("", "prepend payload = @/etc/outside.usda@"),
        ("", "clips = { dictionary default = { asset[] assetPaths = [@../outside.usda@] } }"),
    ],
    ids=["sublayer", "reference", "absolute_payload", "value_clip"],
)
def test_layers_pointing_outside_the_folder_fail_with_uri_escape(tmp_path, header, prim_meta):
    # Not USD at all: had the reader opened it, the error would be parse_error, not uri_escape.
    write(tmp_path / "outside.usda", "this file must never be opened\n")
    root = write(
        tmp_path / "asset" / "root.usda", f'#usda 1.0\n(\n    {header}\n)\ndef Xform "X" (\n    {prim_meta}\n)\n{{}}\n'
    )
    with pytest.raises(IngestError) as e:
        read_usd(root)
    assert e.value.reason == "uri_escape" and "outside.usda" in e.value.message and e.value.path == str(root)


def test_sublayer_inside_the_folder_is_composed(tmp_path):
    write(tmp_path / "asset" / "rig.usda", FOREST)
    root = write(tmp_path / "asset" / "root.usda", "#usda 1.0\n(\n    subLayers = [@./rig.usda@]\n)\n")
    assert read_usd(root).assets[0].skeleton.num_joints == 4


def test_unparsable_file_fails_with_parse_error(tmp_path):
    with pytest.raises(IngestError) as e:
        read_usd(write(tmp_path / "bad.usda", '#usda 1.0\ndef Xform "X" ( oops\n'))
    assert e.value.reason == "parse_error"


def test_missing_pxr_names_the_usd_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pxr", None)
    monkeypatch.delitem(sys.modules, "mobjaverse.readers.usd")
    with pytest.raises(ImportError, match="`usd` extra"):
        importlib.import_module("mobjaverse.readers.usd")
    with pytest.raises(IngestError) as e:
        read_file(write(tmp_path / "x.usda", FOREST))
    assert e.value.reason == "missing_dependency"


def test_usdz_package_is_read(tmp_path):
    from pxr import Sdf, UsdUtils

    src = write(tmp_path / "forest.usda", FOREST)
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(tmp_path / "forest.usdz"))
    a = read_file(tmp_path / "forest.usdz").assets[0]
    assert a.skeleton.num_joints == 4 and a.mesh is not None and a.provenance.source_format == "usdz"


CHAIN = f"""#usda 1.0
(
    metersPerUnit = 1
)
def Skeleton "Skel"
{{
    uniform token[] joints = JOINTS
    uniform matrix4d[] bindTransforms = [{IDENT}, {translate(0, 1, 0)}, {translate(0, 2, 0)}]
}}
"""


def test_skeleton_outside_a_skelroot_is_read_skeleton_only(tmp_path):
    result = read_usd(write(tmp_path / "chain.usda", CHAIN.replace("JOINTS", '["a", "a/b", "a/b/c"]')))
    a, c = result.assets[0], result.clips[0]
    assert a.mesh is None and any("skeleton only" in w for w in result.warnings)
    assert c.motion.num_frames == 1 and any("holds the bind pose" in w for w in result.warnings)
    np.testing.assert_array_equal(a.skeleton.parents, [-1, 0, 1])
    np.testing.assert_allclose(a.skeleton.rest_positions, [[0, 0, 0], [0, 1, 0], [0, 2, 0]], atol=1e-6)


def test_joints_listed_child_first_fail_clearly(tmp_path):
    # UsdSkel itself rejects a joint order that names a child before its parent.
    with pytest.raises(IngestError) as e:
        read_usd(write(tmp_path / "bad.usda", CHAIN.replace("JOINTS", '["a/b", "a", "a/b/c"]')))
    assert e.value.reason == "invalid_skeleton" and "/Skel" in e.value.message


@pytest.mark.parametrize(
    "limits, text",
    [
        (Limits(max_joints=2), FOREST),
        (Limits(max_frames=5), Z_UP_CM_LEG),
        (Limits(max_nodes=2), FOREST),
        (Limits(max_vertices=3), FOREST),
    ],
    ids=["joints", "frames", "prims", "vertices"],
)
def test_limits_refuse_oversized_stages(tmp_path, limits, text):
    with pytest.raises(IngestError) as e:
        read_usd(write(tmp_path / "big.usda", text), limits=limits)
    assert e.value.reason == "too_large"


def test_assets_and_clips_become_table_rows(tmp_path):
    from mobjaverse import records

    result = read_usd(write(tmp_path / "leg.usda", Z_UP_CM_LEG))
    back = records.row_to_asset(records.asset_to_row(result.assets[0]))
    assert back.meta["mesh_prims"] == [{"path": "/Rig/Leg", "start": 0, "count": 4}]
    np.testing.assert_array_equal(back.skin.joints, result.assets[0].skin.joints)
    clip = records.row_to_clip(records.clip_to_row(result.clips[0]))
    np.testing.assert_allclose(clip.world()[1], result.clips[0].world()[1], atol=1e-6)

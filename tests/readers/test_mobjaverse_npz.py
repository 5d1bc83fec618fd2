"""The public Mobjaverse release reader: lossless FK against the authors' FK, mesh, skin, splits, safety."""

from __future__ import annotations

import io
import os
import pickle
import zipfile

import numpy as np
import pytest

from mobjaverse import kinematics, quat
from mobjaverse.readers import mobjaverse_npz as mnpz
from mobjaverse.readers import read_file
from mobjaverse.readers.base import IngestError, Limits

from .npz_fixtures import npz_arrays, write_fake_release

#: Blender Z up -> our Y up, as a 4x4.
AXES = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])


@pytest.fixture()
def release(tmp_path):
    mnpz.clear_datalist_cache()
    truth = write_fake_release(tmp_path)
    yield tmp_path, truth
    mnpz.clear_datalist_cache()


def authors_fk(parents, local, basis) -> np.ndarray:
    """``G[root] = L[root] @ B[root]``, ``G[i] = G[p] @ inv(L[p]) @ L[i] @ B[i]``: ``(T, J, 4, 4)``."""
    g = np.zeros(basis.shape)
    for i, p in enumerate(parents):
        lb = local[i] @ basis[:, i]
        g[:, i] = lb if p < 0 else g[:, p] @ np.linalg.inv(local[p]) @ lb
    return g


def test_fk_matches_authors_fk_after_world_and_axis_map(release):
    root, truth = release
    for ident in truth:
        raw = dict(np.load(truth[ident]["path"], allow_pickle=True))  # our own fixture, trusted
        res = mnpz.read_npz(truth[ident]["path"])
        clip = res.clips[0]
        g = (
            AXES
            @ raw["matrix_world"].astype(np.float64)
            @ authors_fk(
                raw["parents"], raw["matrix_local"].astype(np.float64), raw["matrix_basis"].astype(np.float64)
            )
        )
        rot, pos = clip.world()
        ext = clip.skeleton.extent()
        assert clip.motion.num_frames == len(raw["matrix_basis"]) and clip.motion.fps == 30.0
        np.testing.assert_allclose(pos, g[..., :3, 3], atol=1e-5 * ext)
        lin = g[..., :3, :3]
        scale = np.cbrt(np.linalg.det(lin))[..., None, None]
        assert np.abs(quat.to_matrix(rot) - lin / scale).max() < 1e-5
        # the rest pose is the same chain with identity basis
        rest = AXES @ raw["matrix_world"] @ raw["matrix_local"].astype(np.float64)
        np.testing.assert_allclose(clip.skeleton.rest_positions, rest[:, :3, 3], atol=1e-5 * ext)
        assert clip.skeleton.joint_names is None  # ['none'] means no names
        assert clip.provenance.source_format == "mobjaverse_npz" and clip.provenance.source_fps == 30.0


def test_categories_splits_and_ids(release):
    root, truth = release
    paths = list(mnpz.iter_release(root))
    assert [p.parent.name for p in paths] == sorted(truth)
    for p in paths:
        clip = read_file(p).clips[0]  # dispatch by extension
        t = truth[p.parent.name]
        assert clip.meta["mobjaverse_id"] == p.parent.name
        assert clip.meta.get("category") == t["category"]
        assert clip.meta.get("split") == t["split"]
        if t["category"] is not None:
            assert clip.meta["category_inferred"] is False
    assert {t["split"] for t in truth.values()} >= {"train", "val_seen", "val_unseen"}


def test_datalist_is_parsed_once_per_root(release):
    root, truth = release
    ids = sorted(truth)
    first = mnpz.read_npz(truth[ids[0]]["path"]).clips[0]
    for f in (root / "datalist").rglob("*.txt"):
        f.write_text("")  # a reparse would now find nothing
    second = mnpz.read_npz(truth[ids[2]]["path"]).clips[0]
    assert first.meta["category"] == truth[ids[0]]["category"]
    assert second.meta["category"] == truth[ids[2]]["category"]
    mnpz.clear_datalist_cache()
    assert "category" not in mnpz.read_npz(truth[ids[2]]["path"]).clips[0].meta


def test_explicit_release_root(release, tmp_path_factory):
    root, truth = release
    ident = sorted(truth)[0]
    lone = tmp_path_factory.mktemp("elsewhere") / ident
    lone.mkdir()
    (lone / "raw_data.npz").write_bytes(truth[ident]["path"].read_bytes())
    assert "category" not in mnpz.read_npz(lone / "raw_data.npz").clips[0].meta
    clip = mnpz.read_npz(lone / "raw_data.npz", release_root=root).clips[0]
    assert clip.meta["category"] == truth[ident]["category"]


def test_mesh_uvs_skin_texture_lossless(release):
    root, truth = release
    for k, ident in enumerate(sorted(truth)):
        raw = dict(np.load(truth[ident]["path"], allow_pickle=True))
        asset = mnpz.read_npz(truth[ident]["path"]).assets[0]
        mesh, n = asset.mesh, len(raw["vertices"])
        source = np.r_[np.arange(n), asset.meta.get("split_vertex_source", [])].astype(np.int64)
        assert asset.meta.get("num_source_vertices", n) == n
        assert len(source) == len(mesh.vertices) > n  # the fixture has seams
        # positions: Blender world, then the axis map; copies share their source's position
        expect = raw["vertices"].astype(np.float64) @ AXES[:3, :3].T
        np.testing.assert_allclose(mesh.vertices, expect[source], atol=1e-6)
        np.testing.assert_array_equal(source[mesh.faces], raw["faces"])  # original faces recovered
        np.testing.assert_array_equal(mesh.uvs[mesh.faces.ravel()], raw["uvs"])  # every corner's UV, bit for bit
        dense = np.zeros((len(mesh.vertices), asset.skeleton.num_joints), np.float32)
        np.add.at(dense, (np.arange(len(dense))[:, None], asset.skin.joints), asset.skin.weights)
        np.testing.assert_allclose(dense, raw["skin"][source], atol=1e-6)
        assert asset.meta["mesh_names"] == ["Body"] and asset.meta["armature_name"] == f"Armature{k}"
        if k == 0:
            (tex,) = mesh.textures
            assert tex.mime == "image/png" and tex.data.startswith(b"\x89PNG")
            image = pytest.importorskip("PIL.Image")

            np.testing.assert_array_equal(np.asarray(image.open(io.BytesIO(tex.data))), raw["texture"])
        if k == 1:
            assert not np.any(asset.joint_skin_weight)  # an all-zero skin stays all zero


def test_skinned_mesh_matches_authors_world_skinning(release):
    root, truth = release
    ident = sorted(truth)[2]
    raw = dict(np.load(truth[ident]["path"], allow_pickle=True))
    res = mnpz.read_npz(truth[ident]["path"])
    asset, clip = res.assets[0], res.clips[0]
    w = raw["matrix_world"].astype(np.float64)
    local = raw["matrix_local"].astype(np.float64)
    g = authors_fk(raw["parents"], local, raw["matrix_basis"].astype(np.float64))
    t = 9
    mats = w @ g[t] @ np.linalg.inv(local) @ np.linalg.inv(w)  # the authors' skinning, Blender world space
    v = np.c_[raw["vertices"].astype(np.float64), np.ones(len(raw["vertices"]))]
    expect = np.einsum("nj,jab,nb->na", raw["skin"].astype(np.float64), mats, v)[:, :3] @ AXES[:3, :3].T
    rot, pos = clip.world()
    ours = kinematics.linear_blend_skin(
        asset.mesh.vertices,
        asset.skin.joints,
        asset.skin.weights,
        kinematics.skinning_matrices(clip.skeleton.rest_rotations, clip.skeleton.rest_positions, rot[t], pos[t]),
    )
    assert np.abs(ours[: len(expect)] - expect).max() < 1e-5 * clip.skeleton.extent()


def test_resample_to_other_fps(release):
    root, truth = release
    path = truth[sorted(truth)[0]]["path"]
    c30 = mnpz.read_npz(path).clips[0]
    c15 = mnpz.read_npz(path, fps=15.0).clips[0]
    assert c15.motion.fps == 15.0 and c15.motion.num_frames == (c30.motion.num_frames - 1) // 2 + 1
    np.testing.assert_allclose(c15.world()[1], c30.world()[1][::2], atol=1e-6)
    assert c15.provenance.source_fps == 30.0


def test_pose_scale_is_dropped_with_a_warning(tmp_path):
    arrays = npz_arrays(0)
    arrays["matrix_basis"][3, 2, :3, :3] *= 1.5
    np.savez(tmp_path / "raw_data.npz", **arrays)
    res = mnpz.read_npz(tmp_path / "raw_data.npz")
    assert any("scale dropped" in w for w in res.warnings)


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _npy_object_member(payload: bytes) -> bytes:
    header = "{'descr': '|O', 'fortran_order': False, 'shape': (), }"
    header += " " * (-(10 + len(header) + 1) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + payload


def test_malicious_pickle_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    good = io.BytesIO()
    np.savez(good, **{k: v for k, v in npz_arrays(0).items() if v is not None})
    path = tmp_path / "raw_data.npz"
    path.write_bytes(good.getvalue())
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("texture_slot.npy", _npy_object_member(pickle.dumps(_Evil(marker), protocol=3)))
    with pytest.raises(IngestError) as e:
        mnpz.read_npz(path)
    assert e.value.reason == "unsafe_pickle" and "system" in e.value.message
    assert not marker.exists()


class _Huge:
    """Pickles as a call of a builtin that asks for memory in proportion to a number, not to the file."""

    def __init__(self, call):
        self.call = call

    def __reduce__(self):
        return self.call


@pytest.mark.parametrize(
    "call",
    [(bytearray, (1 << 33,)), (list, (range(300_000_000),)), (range, (10**12,))],
    ids=["bytearray-8GiB", "list-range-3e8", "range"],
)
def test_pickles_that_allocate_from_a_number_are_refused(tmp_path, call):
    good = io.BytesIO()
    np.savez(good, **{k: v for k, v in npz_arrays(0).items() if v is not None})
    path = tmp_path / "raw_data.npz"
    path.write_bytes(good.getvalue())
    payload = pickle.dumps(_Huge(call), protocol=3)
    assert len(payload) < 200  # a few bytes of file
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("texture_slot.npy", _npy_object_member(payload))
    with pytest.raises(IngestError) as e:
        mnpz.read_npz(path)
    assert e.value.reason == "unsafe_pickle" and "builtins" in e.value.message


def test_object_arrays_of_plain_values_load(tmp_path):
    path = tmp_path / "x.npz"
    value = {"k": [1, "two", 3.0, (4, b"\x00"), {"n": None}], "names": ["hip", "knee"], "f": np.float32(2.5)}
    np.savez(path, a=None, b=np.array(value, dtype=object), c=np.arange(3), d=np.array(["a", None], dtype=object))
    out = mnpz.load_npz(path)
    assert out["a"].item() is None and out["b"].item() == value and list(out["d"]) == ["a", None]
    np.testing.assert_array_equal(out["c"], np.arange(3))


@pytest.mark.parametrize(
    "content, reason",
    [(b"", "empty_file"), (b"PK\x03\x04garbage" * 8, "parse_error"), (os.urandom(512), "parse_error")],
)
def test_bad_files(tmp_path, content, reason):
    path = tmp_path / "raw_data.npz"
    path.write_bytes(content)
    with pytest.raises(IngestError) as e:
        mnpz.read_npz(path)
    assert e.value.reason == reason and str(path) in str(e.value)


def test_other_npz_is_not_mobjaverse(tmp_path):
    np.savez(tmp_path / "other.npz", weights=np.ones(3))
    with pytest.raises(IngestError) as e:
        read_file(tmp_path / "other.npz")
    assert e.value.reason == "not_mobjaverse_npz"


def test_nan_and_limits(tmp_path):
    arrays = npz_arrays(0)
    arrays["matrix_basis"][2, 1, 0, 3] = np.nan
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(IngestError, match="non_finite"):
        mnpz.read_npz(tmp_path / "nan.npz")
    np.savez(tmp_path / "ok.npz", **npz_arrays(0))
    with pytest.raises(IngestError, match="too_large"):
        mnpz.read_npz(tmp_path / "ok.npz", limits=Limits(max_joints=3))


def test_split_corner_uvs_without_seams_adds_nothing():
    faces = np.array([[0, 1, 2], [2, 1, 3]])
    vert_uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    f2, uv2, src = mnpz.split_corner_uvs(faces, vert_uv[faces.ravel()], 4)
    np.testing.assert_array_equal(f2, faces)
    np.testing.assert_array_equal(uv2, vert_uv)
    assert len(src) == 0


def test_records_round_trip(release):
    from mobjaverse import records

    root, truth = release
    res = mnpz.read_npz(truth[sorted(truth)[0]]["path"])
    clip = records.row_to_clip(records.clip_to_row(res.clips[0]))
    asset = records.row_to_asset(records.asset_to_row(res.assets[0]))
    np.testing.assert_array_equal(clip.motion.rotations, res.clips[0].motion.rotations)
    assert clip.meta["split"] == res.clips[0].meta["split"] and clip.meta["mobjaverse_id"] == sorted(truth)[0]
    np.testing.assert_array_equal(asset.mesh.uvs, res.assets[0].mesh.uvs)
    assert asset.meta["split_vertex_source"] == res.assets[0].meta["split_vertex_source"]
    assert asset.mesh.textures[0].data == res.assets[0].mesh.textures[0].data

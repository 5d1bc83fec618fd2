"""glTF reader and writer: real files against an independent evaluator, generated files with known values."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from mobjaverse import kinematics, quat, synthetic
from mobjaverse.readers import read_file
from mobjaverse.readers.gltf import read_gltf
from mobjaverse.readers.gltf_mesh import triangles
from mobjaverse.writers.gltf import write_gltf
from tests.conftest import ASSETS, asset

from .gltf_fixtures import SHORT, USHORT, GltfBuilder, quat_xyzw, skinned_chain, two_bone

REAL = (
    sorted(
        p.relative_to(ASSETS).as_posix()
        for d in ("gltf", "blend")
        for p in (ASSETS / d).glob("*.gl[tb]*")
        if p.suffix in (".gltf", ".glb")
    )
    if ASSETS.is_dir()
    else []
)


# ---- an independent evaluator: pygltflib's object model, our own accessor decoding and 4x4 products ----


class Plain:
    """A glTF file read without the reader: node matrices from keyframe values, world = parent chain product."""

    def __init__(self, path: Path):
        self.g = pygltflib.GLTF2().load(str(path))
        self.folder = path.parent
        self.parent = {c: i for i, n in enumerate(self.g.nodes) for c in n.children or []}

    def _buffer(self, i: int) -> bytes:
        uri = self.g.buffers[i].uri
        if uri is None:
            return self.g.binary_blob()
        if uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        return (self.folder / uri).read_bytes()

    def acc(self, i: int) -> np.ndarray:
        a = self.g.accessors[i]
        dt = np.dtype({5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}[a.componentType])
        n = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
        v = self.g.bufferViews[a.bufferView]
        data = self._buffer(v.buffer)
        stride = v.byteStride or n * dt.itemsize
        start = (v.byteOffset or 0) + (a.byteOffset or 0)
        rows = [np.frombuffer(data, dt, n, start + k * stride) for k in range(a.count)]
        out = np.array(rows, dtype=np.float64).reshape(a.count, n)
        if a.normalized and dt.kind in "iu":
            out = np.maximum(out / np.iinfo(dt).max, -1)
        return out

    def keys(self, anims: list[int]) -> dict[int, dict[str, tuple[np.ndarray, np.ndarray]]]:
        """node -> path -> (key times, key values) of the given animations (the value, not tangents)."""
        out: dict = {}
        for a_i in anims:
            a = self.g.animations[a_i]
            for c in a.channels:
                if c.target.path not in ("translation", "rotation", "scale"):
                    continue
                s = a.samplers[c.sampler]
                t, v = self.acc(s.input)[:, 0], self.acc(s.output)
                if s.interpolation == "CUBICSPLINE":
                    v = v.reshape(len(t), 3, -1)[:, 1]
                out.setdefault(c.target.node, {})[c.target.path] = (t, v)
        return out

    def local(self, i: int, keys: dict, time: float) -> np.ndarray:
        n = self.g.nodes[i]
        if n.matrix is not None and i not in keys:
            return np.array(n.matrix, dtype=np.float64).reshape(4, 4).T
        if n.matrix is not None:
            t, q, s = quat.decompose_matrix(np.array(n.matrix, dtype=np.float64).reshape(4, 4).T)
            trs = {"translation": t, "rotation": quat.to_xyzw(q), "scale": s}
        else:
            trs = {
                "translation": n.translation or [0, 0, 0],
                "rotation": n.rotation or [0, 0, 0, 1],
                "scale": n.scale or [1, 1, 1],
            }
        for path, (kt, kv) in keys.get(i, {}).items():
            hit = np.nonzero(np.abs(kt - time) < 1e-7)[0]
            assert len(hit), f"node {i} {path} has no key at {time}"
            trs[path] = kv[hit[-1]]
        x, y, z, w = np.asarray(trs["rotation"], np.float64) / np.linalg.norm(trs["rotation"])
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        m = np.eye(4)
        m[:3, :3] = r * np.asarray(trs["scale"], np.float64)
        m[:3, 3] = trs["translation"]
        return m

    def world(self, i: int, keys: dict, time: float) -> np.ndarray:
        if i < 0:
            return np.eye(4)
        m = self.local(i, keys, time)
        while i in self.parent:
            i = self.parent[i]
            m = self.local(i, keys, time) @ m
        return m


def common_key_times(keys: dict) -> np.ndarray:
    """Key times (exact file values) at which every channel has a key."""
    all_t = [t for props in keys.values() for t, _ in props.values()]
    if not all_t:
        return np.zeros(1)
    first = all_t[0]
    keep = [all(np.min(np.abs(t - x)) < 1e-7 for t in all_t[1:]) for x in first]
    return first[np.asarray(keep, bool)]


def check_against_plain(path: Path, **read_kw) -> int:
    """Every clip of ``path``, read at its key times, against the plain evaluator. Returns the clips checked."""
    plain = Plain(path)
    first = read_gltf(path, **read_kw)
    for k, clip in enumerate(first.clips):
        keys = plain.keys(clip.meta["animations"])
        times = common_key_times(keys)
        assert len(times) >= 1
        again = read_gltf(path, sample_times=times, **read_kw).clips[k] if keys else clip
        assert again.clip_id == clip.clip_id and again.motion.num_frames == len(times)
        _, got = again.world()
        want = np.array([[plain.world(n, keys, t)[:3, 3] for n in again.meta["joint_nodes"]] for t in times])
        scale = max(again.skeleton.extent(), float(np.ptp(want.reshape(-1, 3), axis=0).max()))
        err = np.abs(got - want).max() / scale
        assert err < 1e-4, f"{path.name} clip {clip.clip_name}: max error {err:.2e} of the skeleton extent"
    return len(first.clips)


# ---- real assets ----


@pytest.mark.parametrize("rel", REAL or ["<no assets>"])
def test_real_file_fk_matches_node_transforms(rel):
    if not REAL:
        pytest.skip(f"real assets folder {ASSETS} is absent")
    assert check_against_plain(asset(rel)) >= 1


@pytest.mark.parametrize("rel", REAL or ["<no assets>"])
def test_real_file_skin_weights(rel):
    if not REAL:
        pytest.skip(f"real assets folder {ASSETS} is absent")
    path = asset(rel)
    plain = Plain(path)
    res = read_gltf(path)
    for a in res.assets:
        clips = [c for c in res.clips if c.asset_id == a.asset_id]
        assert clips
        for c in clips:
            np.testing.assert_allclose(c.joint_skin_weight, a.joint_skin_weight, rtol=1e-6)
        if a.skin is None:
            assert not plain.g.skins and not np.any(a.joint_skin_weight)
            continue
        s = a.skin.weights.sum(1)
        assert np.all(s > 0), "every vertex of these files is skinned"
        np.testing.assert_allclose(s, 1, atol=1e-5)
        # dense (vertex, node) weights straight from the file's JOINTS_n / WEIGHTS_n, through skin.joints
        gskin = plain.g.skins[a.meta["skin"]]
        prim = [
            p
            for n in plain.g.nodes
            if n.skin == a.meta["skin"] and n.mesh is not None
            for p in plain.g.meshes[n.mesh].primitives
        ]
        rows = []
        for p in prim:
            attrs = vars(p.attributes)
            sets = sorted(int(k[8:]) for k in attrs if k.startswith("WEIGHTS_") and attrs[k] is not None)
            dense = np.zeros((plain.acc(attrs["POSITION"]).shape[0], len(plain.g.nodes)))
            for k in sets:
                j, w = plain.acc(attrs[f"JOINTS_{k}"]).astype(int), plain.acc(attrs[f"WEIGHTS_{k}"])
                for col in range(4):
                    np.add.at(dense, (np.arange(len(j)), np.asarray(gskin.joints)[j[:, col]]), w[:, col])
            rows.append(dense)
        dense = np.concatenate(rows)
        dense /= dense.sum(1, keepdims=True)
        ours = np.zeros_like(dense)
        nodes = np.asarray(a.meta["joint_nodes"])
        np.add.at(
            ours,
            (np.arange(len(dense))[:, None].repeat(a.skin.joints.shape[1], 1), nodes[a.skin.joints]),
            a.skin.weights,
        )
        np.testing.assert_allclose(ours, dense, atol=1e-5)


@pytest.mark.parametrize("rel", REAL or ["<no assets>"])
def test_real_file_skinning_matches_gltf_skinning(rel):
    """Our LBS (rest frames from the bind pose) deforms the mesh as glTF does: sum w · W_joint(t) · IBM · v."""
    if not REAL:
        pytest.skip(f"real assets folder {ASSETS} is absent")
    path = asset(rel)
    plain = Plain(path)
    if not plain.g.skins:
        pytest.skip(f"{rel} has no skin")
    res = read_gltf(path)
    a = res.assets[0]
    gskin = plain.g.skins[a.meta["skin"]]
    ibm = plain.acc(gskin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    prim = plain.g.meshes[next(n.mesh for n in plain.g.nodes if n.skin == a.meta["skin"])].primitives[0]
    attrs = vars(prim.attributes)
    v = plain.acc(attrs["POSITION"])
    clip = res.clips[-1]
    keys = plain.keys(clip.meta["animations"])
    t = common_key_times(keys)[len(common_key_times(keys)) // 2]
    joint_mats = np.stack([plain.world(n, keys, t) @ ibm[k] for k, n in enumerate(gskin.joints)])
    want, total = np.zeros_like(v), np.zeros(len(v))
    vh = np.c_[v, np.ones(len(v))]
    for k in sorted(int(s[8:]) for s in attrs if s.startswith("WEIGHTS_") and attrs[s] is not None):
        j, w = plain.acc(attrs[f"JOINTS_{k}"]).astype(int), plain.acc(attrs[f"WEIGHTS_{k}"])
        for col in range(4):
            want += w[:, col : col + 1] * np.einsum("nab,nb->na", joint_mats[j[:, col]], vh)[:, :3]
            total += w[:, col]
    want /= total[:, None]
    c = read_gltf(path, sample_times=[t]).clips[len(res.clips) - 1]
    g_rot, g_pos = c.world()
    mats = kinematics.skinning_matrices(c.skeleton.rest_rotations, c.skeleton.rest_positions, g_rot[0], g_pos[0])
    got = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats)
    extent = float(np.ptp(want, axis=0).max())
    assert np.abs(got - want).max() / extent < 1e-5


def test_fox_three_clips_24_joints():
    res = read_gltf(asset("gltf/Fox.glb"), fps=30)
    assert len(res.assets) == 1 and res.assets[0].skeleton.num_joints == 24
    assert [c.clip_name for c in res.clips] == ["Survey", "Walk", "Run"]
    assert [c.motion.num_frames for c in res.clips] == [103, 22, 35]  # 3.417 s, 0.708 s, 1.158 s at 30 fps
    assert all(c.provenance.source_fps is None and c.provenance.source_format == "glb" for c in res.clips)
    assert res.clips[0].meta["source_time_range"] == pytest.approx([0.0, 3.4166667])
    tex = res.assets[0].mesh.textures
    assert len(tex) == 1 and tex[0].data[:4] == b"\x89PNG" and tex[0].mime == "image/png"
    assert res.assets[0].mesh.uvs.shape == (1728, 2)


def test_greenman_forest_rooted_at_armature():
    res = read_gltf(asset("gltf/greenman.glb"))
    s = res.assets[0].skeleton
    assert s.num_joints == 13 and s.joint_names[0] == "Armature"  # 12 skin joints under a non-joint node
    assert res.assets[0].joint_skin_weight[0] == 0


def test_quad_skin_rest_clip_and_three_weight_sets():
    res = read_gltf(asset("gltf/quad_skin.glb"))
    assert len(res.clips) == 1 and res.clips[0].motion.num_frames == 1 and res.clips[0].meta["rest_pose"]
    assert any("no animation" in w for w in res.warnings)
    assert res.assets[0].skin.joints.shape[1] == 12  # JOINTS_0..2


def test_unskinned_articulated_files():
    res = read_gltf(asset("blend/06_parent-inverse-anim.gltf"))
    assert len(res.assets) == 1 and res.assets[0].skin is None and len(res.clips) == 5
    assert res.assets[0].skeleton.num_joints == 13  # 12 top-level-or-child nodes plus a synthetic root
    assert all(not c.has_skin for c in res.clips)
    res = read_gltf(asset("blend/07_nla-anim.gltf"))
    assert [c.clip_name for c in res.clips] == ["Action2", "Action1", "Action3"]


# ---- generated files with known values ----


def test_linear_slerp_known_value(tmp_path):
    p = two_bone("LINEAR").save_gltf(tmp_path / "a.gltf")
    clip = read_gltf(p, sample_times=[0.0, 0.5, 1.0, 2.0]).clips[0]
    _, pos = clip.world()
    tip = clip.skeleton.joint_names.index("tip")
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(pos[:, tip], [[1, 0, 0], [c, 0, -c], [0, 0, -1], [0, 0, -1]], atol=1e-6)


def test_step_known_values(tmp_path):
    p = two_bone("STEP", "translation", (0.0, 1.0, 2.0), [[0, 0, 0], [0, 1, 0], [0, 2, 0]]).save_glb(
        tmp_path / "s.glb"
    )
    clip = read_gltf(p, sample_times=[0.0, 0.5, 0.999, 1.0, 1.99, 2.5]).clips[0]
    np.testing.assert_allclose(clip.world()[1][:, 0, 1], [0, 0, 0, 1, 1, 2], atol=1e-6)


def test_cubicspline_known_values(tmp_path):
    # keys (in-tangent, value, out-tangent): x goes 0 -> 1 over 1 s with out-tangent 2 at the start, in-tangent 0
    vals = [[0, 0, 0], [0, 0, 0], [2, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0]]
    p = two_bone("CUBICSPLINE", "translation", (0.0, 1.0), vals).save_gltf(tmp_path / "c.gltf")
    clip = read_gltf(p, sample_times=[0.0, 0.25, 0.5, 1.0]).clips[0]
    # Hermite: p(s) = h10(s)*2 + h01(s)*1 with h10 = s^3-2s^2+s, h01 = -2s^3+3s^2: 0.4375 at s=0.25, 0.75 at 0.5
    np.testing.assert_allclose(clip.world()[1][:, 0, 0], [0, 0.4375, 0.75, 1.0], atol=1e-6)


def test_cubicspline_rotation_is_normalised(tmp_path):
    q0, q1 = quat_xyzw([0, 1, 0], 0.0), quat_xyzw([0, 1, 0], np.pi / 2)
    z = [0, 0, 0, 0]
    p = two_bone("CUBICSPLINE", "rotation", (0.0, 1.0), [z, q0, z, z, q1, z]).save_gltf(tmp_path / "r.gltf")
    clip = read_gltf(p, sample_times=[0.5]).clips[0]
    np.testing.assert_allclose(np.linalg.norm(clip.world()[1][0, 1]), 1.0, atol=1e-6)  # the bone keeps its length


def test_quantised_accessors(tmp_path):
    b = two_bone("LINEAR")
    q = np.array([quat_xyzw([0, 1, 0], 0.0), quat_xyzw([0, 1, 0], np.pi / 2)])
    out = b.accessor(q, SHORT, normalized=True)
    b.doc["animations"][0]["samplers"][0]["output"] = out
    p = b.save_glb(tmp_path / "q.glb")
    clip = read_gltf(p, sample_times=[1.0]).clips[0]
    np.testing.assert_allclose(clip.world()[1][0, 1], [0, 0, -1], atol=1e-4)


def test_skinned_chain_under_transformed_armature(tmp_path):
    rot = quat_xyzw([1, 0, 0], -np.pi / 2)  # a Z-up armature node, as Blender writes
    b = skinned_chain(4, armature_rotation=rot, armature_scale=[0.5, 0.5, 0.5])
    for name, save in (("x.glb", b.save_glb), ("x.gltf", b.save_gltf)):
        assert check_against_plain(save(tmp_path / name)) == 1
    res = read_gltf(tmp_path / "x.glb")
    a = res.assets[0]
    assert a.skeleton.num_joints == 4 and a.skeleton.joint_names[0] == "bone0"
    assert a.skin.joints.shape[1] == 8  # two JOINTS/WEIGHTS sets, the second quantised
    np.testing.assert_allclose(a.skin.weights.sum(1), 1, atol=1e-6)
    # rest pose in scene space: the armature's rotation (+Y -> -Z) and scale 0.5 are applied
    np.testing.assert_allclose(a.skeleton.rest_positions[1], [0, 0, -0.25], atol=1e-6)
    np.testing.assert_allclose(a.mesh.vertices[:, 2].min(), -0.75, atol=1e-6)
    assert a.mesh.uvs.shape == (len(a.mesh.vertices), 2)


def test_forest_without_common_ancestor_gets_synthetic_root(tmp_path):
    b = GltfBuilder()
    j0 = b.node(name="a", translation=[1.0, 0, 0])
    j1 = b.node(name="b", translation=[-1.0, 0, 0])
    w = np.zeros((2, 4))
    w[:, 0] = 1
    m = b.skinned_mesh([j0, j1], [[1, 0, 0], [-1, 0, 0]], w, [[0, 0, 0, 0], [1, 0, 0, 0]])
    b.scene([j0, j1, m])
    b.animation([(j0, "translation", [0, 1], [[1, 0, 0], [2, 0, 0]], "LINEAR")])
    p = b.save_gltf(tmp_path / "f.gltf")
    res = read_gltf(p)
    s = res.assets[0].skeleton
    assert s.parents.tolist() == [-1, 0, 0] and s.joint_names[0] == "root"
    assert res.clips[0].meta["joint_nodes"][0] == -1
    np.testing.assert_allclose(res.assets[0].skin.joint_weight, [0, 1, 1])
    assert check_against_plain(p) == 1


def test_per_joint_animations_become_one_clip(tmp_path):
    b = skinned_chain(3)
    anim = b.doc["animations"].pop()
    for c in anim["channels"]:  # one unnamed animation per channel (all nodes distinct but the root's two)
        b.doc["animations"].append({"channels": [dict(c, sampler=0)], "samplers": [anim["samplers"][c["sampler"]]]})
    b.doc["animations"] = b.doc["animations"][:3]  # the three rotation channels: disjoint nodes, one timeline
    p = b.save_gltf(tmp_path / "split.gltf")
    res = read_gltf(p)
    assert len(res.clips) == 1 and res.clips[0].meta["animations"] == [0, 1, 2]
    assert check_against_plain(p) == 1
    for k, a in enumerate(b.doc["animations"]):
        a["name"] = f"wave{k}"
    assert len(read_gltf(b.save_gltf(tmp_path / "named.gltf")).clips) == 3


def test_two_skins_two_assets(tmp_path):
    b = skinned_chain(2)
    w = np.zeros((1, 4))
    w[0, 0] = 1
    extra = b.node(name="other", translation=[3.0, 0, 0])
    m = b.skinned_mesh([extra], [[3, 0, 0]], w, [[0, 0, 0, 0]])
    b.doc["scenes"][0]["nodes"] += [extra, m]
    res = read_gltf(b.save_glb(tmp_path / "two.glb"))
    assert [a.asset_id[-3:] for a in res.assets] == ["-s0", "-s1"]
    assert res.assets[1].skeleton.num_joints == 1
    assert {c.asset_id for c in res.clips} == {a.asset_id for a in res.assets}


def test_strips_fans_and_textures(tmp_path):
    assert triangles(np.arange(5), 5).tolist() == [[0, 1, 2], [2, 1, 3], [2, 3, 4]]
    assert triangles(np.arange(5), 6).tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4]]
    b = skinned_chain(2)
    prim = b.doc["meshes"][0]["primitives"][0]
    prim["mode"] = 5
    png = b"\x89PNG\r\n\x1a\n" + b"\0" * 8
    b.blob += png
    b.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(b.blob) - len(png), "byteLength": len(png)})
    (tmp_path / "tex").mkdir()
    b.doc["images"] = [
        {"uri": "tex/skin%20a.png"},
        {"bufferView": len(b.doc["bufferViews"]) - 1, "mimeType": "image/png"},
    ]
    b.doc["textures"] = [{"source": 0}, {"source": 1}]
    b.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}, "normalTexture": {"index": 1}}]
    prim["material"] = 0
    res = read_gltf(b.save_gltf(tmp_path / "t.gltf", bin_name="t.bin"))
    mesh = res.assets[0].mesh
    n = len(mesh.vertices)
    assert len(mesh.faces) == n - 2
    assert mesh.textures[0].uri == "tex/skin a.png" and mesh.textures[0].data is None
    assert mesh.textures[1].data == png and mesh.textures[1].mime == "image/png"


def test_lines_mode_warns(tmp_path):
    b = skinned_chain(2)
    b.doc["meshes"][0]["primitives"][0]["mode"] = 1
    res = read_gltf(b.save_gltf(tmp_path / "l.gltf"))
    assert len(res.assets[0].mesh.faces) == 0 and any("mode 1" in w for w in res.warnings)


def test_read_file_dispatch_and_fps(tmp_path):
    p = skinned_chain(3).save_glb(tmp_path / "x.glb")
    res = read_file(p, fps=24)
    assert res.clips[0].motion.fps == 24 and res.clips[0].motion.num_frames == 25  # 1 s at 24 fps, both ends
    assert res.clips[0].provenance.sha256 and res.clips[0].provenance.source_format == "glb"


# ---- writer ----


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
@pytest.mark.parametrize("with_asset", [False, True])
def test_writer_round_trip(tmp_path, suffix, with_asset):
    clip = synthetic.make_clip(3, num_joints=12, num_frames=20, seed=1)
    rng = np.random.default_rng(0)
    off = clip.motion.offsets + rng.normal(scale=0.01, size=clip.motion.offsets.shape)  # elastic offsets too
    clip = clip.replace(motion=type(clip.motion)(clip.motion.fps, clip.motion.rotations, off))
    a = synthetic.make_asset(clip) if with_asset else None
    p = write_gltf(clip, tmp_path / f"out{suffix}", a)
    res = read_gltf(p, sample_times=np.arange(clip.motion.num_frames) / clip.motion.fps)
    back = res.clips[0]
    want = clip.world()[1]
    got = back.world()[1]
    scale = clip.skeleton.extent()
    assert back.skeleton.num_joints == clip.skeleton.num_joints
    assert back.meta["joint_nodes"] == list(range(clip.skeleton.num_joints))  # source order kept: parent-first
    assert np.abs(got - want).max() / scale < 1e-5
    np.testing.assert_allclose(back.skeleton.rest_positions, clip.skeleton.rest_positions, atol=1e-5 * scale)
    np.testing.assert_array_equal(back.skeleton.parents, clip.skeleton.parents)
    if with_asset:
        back_a = res.assets[0]
        np.testing.assert_allclose(back_a.mesh.vertices, a.mesh.vertices, atol=1e-5 * scale)
        np.testing.assert_allclose(back_a.joint_skin_weight, a.joint_skin_weight, rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(back_a.mesh.faces, a.mesh.faces)
    # default fps grid: same frames
    assert read_gltf(p, fps=clip.motion.fps).clips[0].motion.num_frames == clip.motion.num_frames


def test_writer_refuses_other_suffix(tmp_path):
    with pytest.raises(ValueError, match="writes .gltf or .glb"):
        write_gltf(synthetic.make_clip(0, num_joints=3, num_frames=2), tmp_path / "x.fbx")


def test_writer_gltf_is_valid_for_pygltflib(tmp_path):
    clip = synthetic.make_clip(0, num_joints=5, num_frames=4)
    p = write_gltf(clip, tmp_path / "v.glb", synthetic.make_asset(clip))
    g = pygltflib.GLTF2().load(str(p))
    assert len(g.nodes) == 6 and len(g.skins) == 1 and len(g.animations[0].channels) == 10
    assert g.accessors[g.meshes[0].primitives[0].attributes.JOINTS_0].componentType == USHORT

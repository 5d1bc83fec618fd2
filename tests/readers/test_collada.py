"""Collada reader: real files against an independent evaluator, generated files with known values and bad inputs."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import kinematics
from mobjaverse.readers import engine_for, read_file
from mobjaverse.readers.base import IngestError, Limits
from mobjaverse.readers.collada import read_collada
from tests.conftest import ASSETS, asset

REAL = sorted(p.name for p in (ASSETS / "dae").glob("*.dae")) if (ASSETS / "dae").is_dir() else []
SKINNED = [f for f in REAL if f != "animated-blender-cube.dae"]


# ---- an independent evaluator: the file's own transform stacks and keyframes, multiplied up the parent chain ----


def _rodrigues(axis, degrees) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(degrees)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.cos(a) * np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * np.outer(k, k)


class Plain:
    """A Collada file read without the reader, in its own axes and units."""

    def __init__(self, path: Path):
        self.root = ET.parse(path).getroot()
        self.ns = self.root.tag.split("}")[0] + "}" if self.root.tag.startswith("{") else ""
        self.ids = {e.get("id"): e for e in self.root.iter() if e.get("id")}
        self.parent = {c: p for p in self.root.iter() for c in p if c.tag == self.ns + "node"}
        unit = self.root.find(f"{self.ns}asset/{self.ns}unit")
        self.meter = float(unit.get("meter")) if unit is not None else 1.0
        up = self.root.findtext(f"{self.ns}asset/{self.ns}up_axis", "Y_UP").strip()
        self.axes = {
            "Z_UP": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]),
            "Y_UP": np.eye(3),
            "X_UP": np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]),
        }[up]
        self.keys = {}  # (node id, sid) -> list of (member, times, values)
        for ch in self.root.iter(self.ns + "channel"):
            node_id, rest = ch.get("target").split("/")
            sid, _, member = rest.partition(".")
            sampler = self.ids[ch.get("source")[1:]]
            src = {i.get("semantic"): self.ids[i.get("source")[1:]] for i in sampler.findall(self.ns + "input")}
            times = self.array(src["INPUT"])
            values = self.array(src["OUTPUT"]).reshape(len(times), -1)
            self.keys.setdefault((node_id, sid), []).append((member, times, values))

    def array(self, source: ET.Element) -> np.ndarray:
        return np.array(source.find(self.ns + "float_array").text.split(), float)

    def key_times(self) -> np.ndarray:
        return np.unique(np.concatenate([t for v in self.keys.values() for _, t, _ in v]))

    def local(self, node: ET.Element, time: float | None) -> np.ndarray:
        m = np.eye(4)
        for el in node:
            tag = el.tag[len(self.ns) :]
            if tag not in ("matrix", "translate", "rotate", "scale"):
                continue
            v = np.array(el.text.split(), float)
            for member, times, values in self.keys.get((node.get("id"), el.get("sid")), []):
                if time is None:
                    continue
                k = int(np.argmin(np.abs(times - time)))
                assert abs(times[k] - time) < 1e-9, "the evaluator only knows key times"
                if member:
                    v[{"X": 0, "Y": 1, "Z": 2, "ANGLE": 3}[member]] = values[k, 0]
                else:
                    v = values[k].copy()
            e = np.eye(4)
            if tag == "matrix":
                e = v.reshape(4, 4)
            elif tag == "translate":
                e[:3, 3] = v
            elif tag == "rotate":
                e[:3, :3] = _rodrigues(v[:3], v[3])
            else:
                e[:3, :3] = np.diag(v)
            m = m @ e
        return m

    def world(self, node_id: str, time: float | None) -> np.ndarray:
        node = self.ids[node_id]
        m = self.local(node, time)
        while node in self.parent:
            node = self.parent[node]
            m = self.local(node, time) @ m
        return m

    def to_ours(self, p: np.ndarray) -> np.ndarray:
        return self.meter * p @ self.axes.T

    def skin(self):
        """Bind shape matrix, joint names, inverse bind matrices, positions and the dense weight matrix."""
        s = next(self.root.iter(self.ns + "skin"))
        bsm = np.array(s.findtext(self.ns + "bind_shape_matrix").split(), float).reshape(4, 4)
        src = {i.get("semantic"): self.ids[i.get("source")[1:]] for i in s.findall(f"{self.ns}joints/{self.ns}input")}
        names = src["JOINT"].find(self.ns + "Name_array").text.split()
        ibm = self.array(src["INV_BIND_MATRIX"]).reshape(-1, 4, 4)
        geom = self.ids[s.get("source")[1:]]
        vin = geom.find(f"{self.ns}mesh/{self.ns}vertices/{self.ns}input[@semantic='POSITION']")
        pos = self.array(self.ids[vin.get("source")[1:]]).reshape(-1, 3)
        vw = s.find(self.ns + "vertex_weights")
        wsrc = self.ids[vw.find(f"{self.ns}input[@semantic='WEIGHT']").get("source")[1:]]
        w = self.array(wsrc)
        vc = np.array(vw.findtext(self.ns + "vcount").split(), int)
        v = np.array(vw.findtext(self.ns + "v").split(), int).reshape(-1, 2)
        dense = np.zeros((len(pos), len(names)))
        k = 0
        for i, c in enumerate(vc):
            for j, wi in v[k : k + c]:
                dense[i, j] += w[wi]
            k += c
        return bsm, names, ibm, pos, dense


def _read(name: str, **kw):
    return read_collada(asset(f"dae/{name}"), **kw)


# ---- real files ----


@pytest.mark.parametrize("name", REAL)
def test_every_real_file_ingests(name):
    res = _read(name)
    assert res.assets and res.clips
    for c in res.clips:
        assert c.motion.num_frames > 1 and c.provenance.source_format == "dae"
        assert np.all(np.isfinite(c.motion.rotations)) and np.all(np.isfinite(c.motion.offsets))


@pytest.mark.parametrize("name", REAL)
def test_joint_world_positions_match_independent_evaluator(name):
    plain = Plain(asset(f"dae/{name}"))
    times = plain.key_times()
    res = _read(name, sample_times=times)
    for clip in res.clips:
        _, got = clip.world()  # (T, J, 3)
        want = np.array(
            [
                [
                    np.zeros(3) if n is None else plain.to_ours(plain.world(n, t)[:3, 3])
                    for n in clip.meta["joint_nodes"]
                ]
                for t in times
            ]
        )
        tol = 1e-4 * max(clip.skeleton.extent(), float(np.ptp(want.reshape(-1, 3), axis=0).max()))
        np.testing.assert_allclose(got, want, atol=tol)
        assert np.ptp(got, axis=0).max() > 10 * tol  # the clip really moves


@pytest.mark.parametrize("name", SKINNED)
def test_skin_weights_sum_to_one_and_match_the_file(name):
    a = _read(name).assets[0]
    np.testing.assert_allclose(a.skin.weights.sum(1), 1.0, atol=1e-5)
    _, names, _, _, dense = Plain(asset(f"dae/{name}")).skin()
    dense /= dense.sum(1, keepdims=True)
    ours = np.zeros((len(dense), a.skeleton.num_joints))
    np.add.at(ours, (np.arange(len(dense))[:, None].repeat(a.skin.joints.shape[1], 1), a.skin.joints), a.skin.weights)
    by_name = {n: j for j, n in enumerate(a.meta["joint_nodes"])}
    np.testing.assert_allclose(ours[:, [by_name[n] for n in names]], dense, atol=1e-5)


def test_control_bones_have_zero_skin_weight():
    a = _read("leg-with-control-bones.dae").assets[0]
    names = a.skeleton.joint_names
    weight = dict(zip(names, a.joint_skin_weight, strict=True))
    zero = {n for n, w in weight.items() if w == 0}
    assert zero == {"Armature", "Leg.Control.L", "Foot.Roll.L", "Leg.IK.L", "Toe.Control.L", "Leg.Pole.Target.L"}
    assert all(weight[n] > 1 for n in ("Upper.Leg.L", "Lower.Leg.L", "Foot.L", "Toe.L"))
    par = a.skeleton.parents
    children = {names[p] for p in par[1:]}
    zero_leaves = {n for n in zero if n not in children}
    assert zero_leaves == {"Leg.IK.L", "Toe.Control.L", "Leg.Pole.Target.L"}  # what pruning may remove
    assert names[par[names.index("Foot.L")]] == "Leg.Control.L"  # a zero-weight joint inside the chain stays


@pytest.mark.parametrize("name", SKINNED)
def test_rest_pose_skinning_is_the_bind_shape(name):
    plain = Plain(asset(f"dae/{name}"))
    bsm, _, _, pos, _ = plain.skin()
    a = _read(name).assets[0]
    bound = plain.to_ours((np.c_[pos, np.ones(len(pos))] @ bsm.T)[:, :3])
    np.testing.assert_allclose(a.mesh.vertices, bound, atol=1e-5 * np.ptp(bound, axis=0).max())
    s = a.skeleton
    mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, s.rest_rotations, s.rest_positions)
    out = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats)
    np.testing.assert_allclose(out, bound, atol=1e-5 * np.ptp(bound, axis=0).max())


@pytest.mark.parametrize("name", SKINNED)
def test_animated_skinning_matches_collada_formula(name):
    plain = Plain(asset(f"dae/{name}"))
    bsm, names, ibm, pos, dense = plain.skin()
    times = plain.key_times()
    res = _read(name, sample_times=times)
    a, clip = res.assets[0], res.clips[0]
    g_rot, g_pos = clip.world()
    s = a.skeleton
    size = np.ptp(a.mesh.vertices, axis=0).max()
    moved = 0.0
    for k, t in enumerate(times):
        mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, g_rot[k], g_pos[k])
        ours = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats)
        v = np.c_[pos, np.ones(len(pos))]
        skin_mats = np.stack([plain.world(n, t) @ ibm[j] @ bsm for j, n in enumerate(names)])  # names are ids here
        want = np.einsum("nj,jab,nb->na", dense / dense.sum(1, keepdims=True), skin_mats, v)[:, :3]
        np.testing.assert_allclose(ours, plain.to_ours(want), atol=1e-4 * size)
        moved = max(moved, float(np.abs(ours - a.mesh.vertices).max()))
    assert moved > 1e-2 * size


def test_unskinned_animation_is_a_node_skeleton():
    res = _read("animated-blender-cube.dae")
    (a,) = res.assets
    assert a.mesh is None and a.skin is None and a.meta["skin"] is None
    assert a.skeleton.joint_names == ("Cube",) and not res.clips[0].has_skin
    # Z_UP: the cube's key at 0.4166666 s is location (2, 0, 2) in the file, (2, 2, 0) here
    _, p = read_collada(asset("dae/animated-blender-cube.dae"), sample_times=[0.4166666]).clips[0].world()
    np.testing.assert_allclose(p[0, 0], [2, 2, 0], atol=1e-6)


def test_dispatch_reads_dae_natively():
    assert engine_for("x.dae") == "native" and engine_for("x.DAE", "blender") == "blender"
    res = read_file(asset("dae/two-skinned-cubes.dae"))
    assert res.assets[0].skeleton.num_joints == 3 and res.clips[0].provenance.source_format == "dae"


# ---- generated files ----

GOOD = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit meter="{meter}"/><up_axis>{up}</up_axis></asset>
  <library_images><image id="img"><init_from>{image}</init_from></image></library_images>
  <library_geometries><geometry id="g"><mesh>
    <source id="g-pos"><float_array id="g-pos-a" count="12">0 0 0 1 0 0 0 1 0 1 1 0</float_array>
      <technique_common><accessor source="#g-pos-a" count="4" stride="3"/></technique_common></source>
    <source id="g-uv"><float_array id="g-uv-a" count="8">0 0 1 0 0 1 1 1</float_array>
      <technique_common><accessor source="#g-uv-a" count="4" stride="2"/></technique_common></source>
    <vertices id="g-v"><input semantic="POSITION" source="#g-pos"/></vertices>
    <polylist count="1"><input semantic="VERTEX" source="#g-v" offset="0"/>
      <input semantic="TEXCOORD" source="#g-uv" offset="1" set="0"/>
      <vcount>4</vcount><p>0 0 1 1 3 3 2 2</p></polylist>
  </mesh></geometry></library_geometries>
  <library_animations><animation id="a">
    <source id="a-in"><float_array id="a-in-a" count="3">0 1 2</float_array>
      <technique_common><accessor source="#a-in-a" count="3" stride="1"/></technique_common></source>
    <source id="a-out"><float_array id="a-out-a" count="3">0 {angle} 0</float_array>
      <technique_common><accessor source="#a-out-a" count="3" stride="1"/></technique_common></source>
    <source id="a-int"><Name_array id="a-int-a" count="3">{interp} {interp} {interp}</Name_array>
      <technique_common><accessor source="#a-int-a" count="3" stride="1"/></technique_common></source>
    <sampler id="a-s"><input semantic="INPUT" source="#a-in"/><input semantic="OUTPUT" source="#a-out"/>
      <input semantic="INTERPOLATION" source="#a-int"/></sampler>
    <channel source="#a-s" target="{target}"/>
  </animation></library_animations>
  <library_controllers><controller id="c"><skin source="#g">
    <bind_shape_matrix>1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1</bind_shape_matrix>
    <source id="c-j"><Name_array id="c-j-a" count="2">b0 {joint1}</Name_array>
      <technique_common><accessor source="#c-j-a" count="2" stride="1"/></technique_common></source>
    <source id="c-ibm"><float_array id="c-ibm-a" count="32">1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1
      1 0 0 -1 0 1 0 0 0 0 1 0 0 0 0 1</float_array>
      <technique_common><accessor source="#c-ibm-a" count="2" stride="16"/></technique_common></source>
    <source id="c-w"><float_array id="c-w-a" count="2">1 0.5</float_array>
      <technique_common><accessor source="#c-w-a" count="2" stride="1"/></technique_common></source>
    <joints><input semantic="JOINT" source="#c-j"/><input semantic="INV_BIND_MATRIX" source="#c-ibm"/></joints>
    <vertex_weights count="4"><input semantic="JOINT" source="#c-j" offset="0"/>
      <input semantic="WEIGHT" source="#c-w" offset="1"/>
      <vcount>1 2 1 2</vcount><v>0 0 0 1 1 1 0 0 0 1 1 1</v></vertex_weights>
  </skin></controller></library_controllers>
  <library_visual_scenes><visual_scene id="s">
    <node id="arm" name="arm"><translate sid="location">0 0 {lift}</translate>
      <node id="n0" sid="b0" name="b0" type="JOINT">
        <node id="n1" sid="b1" name="b1" type="JOINT"><translate sid="t">1 0 0</translate>
          <rotate sid="rz">0 0 1 0</rotate>{extra}</node>
      </node>
    </node>
    <node id="mesh"><instance_controller url="{controller}"><skeleton>#n0</skeleton></instance_controller></node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""
DEFAULTS = dict(
    meter="1",
    up="Y_UP",
    image="tex.png",
    angle="90",
    interp="LINEAR",
    target="n1/rz.ANGLE",
    joint1="b1",
    lift="0",
    extra="",
    controller="#c",
)


def make(tmp_path: Path, name: str = "gen.dae", **changes) -> Path:
    p = tmp_path / name
    p.write_text(GOOD.format(**{**DEFAULTS, **changes}))
    return p


def fails(path: Path, reason: str, **kw) -> IngestError:
    with pytest.raises(IngestError) as e:
        read_collada(path, **kw)
    assert e.value.reason == reason, e.value
    assert str(path) in str(e.value)
    return e.value


def test_generated_file_known_values(tmp_path):
    res = read_collada(make(tmp_path), sample_times=[0.0, 0.5, 1.0, 2.0])
    (a,), (clip,) = res.assets, res.clips
    assert a.skeleton.joint_names == ("b0", "b1") and a.mesh.faces.shape == (2, 3)
    np.testing.assert_allclose(a.mesh.uvs, [[0, 0], [1, 0], [0, 1], [1, 1]])
    assert a.mesh.textures[0].uri == "tex.png"
    # vertex 1 is half b0, half b1 (weights 0.5 and 0.5 once normalised)
    np.testing.assert_allclose(a.skin.weights[1], [0.5, 0.5])
    _, p = clip.world()
    m, _ = clip.world()
    np.testing.assert_allclose(p[:, 1], [[1, 0, 0]] * 4, atol=1e-6)
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(m[:, 1, 0]), 0, 1)))
    np.testing.assert_allclose(ang, [0, 45, 90, 0], atol=1e-4)


def test_bind_pose_differs_from_scene_pose(tmp_path):
    # the scene lifts the rig by 2 along z after binding at the origin: Collada skins with the posed joints times
    # the inverse bind matrices, so vertices follow the lift; at t=1 b1 has turned 90 degrees about z
    res = read_collada(make(tmp_path, lift="2"), sample_times=[0.0, 1.0])
    a, clip = res.assets[0], res.clips[0]
    s = a.skeleton
    g_rot, g_pos = clip.world()
    want = [[[0, 0, 2], [1, 0, 2], [0, 1, 2], [1, 1, 2]], [[0, 0, 2], [1, 0, 2], [0, 1, 2], [0.5, 0.5, 2]]]
    for k in range(2):
        mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, g_rot[k], g_pos[k])
        out = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats)
        np.testing.assert_allclose(out, want[k], atol=1e-6)


def test_units_and_up_axis(tmp_path):
    # Z_UP, centimetres: the joint lifted 100 units along the file's Z is 1 m up along our Y
    res = read_collada(make(tmp_path, meter="0.01", up="Z_UP", lift="100"), sample_times=[0.0])
    _, p = res.clips[0].world()
    np.testing.assert_allclose(p[0], [[0, 1, 0], [0.01, 1, 0]], atol=1e-6)
    np.testing.assert_allclose(res.assets[0].mesh.vertices[3], [0.01, 0, -0.01], atol=1e-7)


@pytest.mark.parametrize("interp, half", [("STEP", 0.0), ("LINEAR", 45.0)])
def test_step_and_linear(tmp_path, interp, half):
    res = read_collada(make(tmp_path, interp=interp), sample_times=[0.5, 1.0])
    m, _ = res.clips[0].world()
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(m[:, 1, 0]), 0, 1)))
    np.testing.assert_allclose(ang, [half, 90], atol=1e-4)


def test_bezier_with_time_value_tangents(tmp_path):
    # ease-in-out tangents: flat at both keys; halfway in time the curve is halfway in value, a quarter is not
    p = make(tmp_path, interp="BEZIER")
    tangents = '<input semantic="IN_TANGENT" source="#a-it"/><input semantic="OUT_TANGENT" source="#a-ot"/>'
    text = p.read_text().replace(
        '<input semantic="INTERPOLATION" source="#a-int"/>',
        '<input semantic="INTERPOLATION" source="#a-int"/>' + tangents,
    )
    tans = """<source id="a-it"><float_array id="a-it-a" count="6">-0.5 0 0.5 90 1.5 0</float_array>
      <technique_common><accessor source="#a-it-a" count="3" stride="2"/></technique_common></source>
    <source id="a-ot"><float_array id="a-ot-a" count="6">0.5 0 1.5 90 2.5 0</float_array>
      <technique_common><accessor source="#a-ot-a" count="3" stride="2"/></technique_common></source>"""
    p.write_text(text.replace('<sampler id="a-s">', tans + '<sampler id="a-s">'))
    m, _ = read_collada(p, sample_times=[0.25, 0.5, 1.0]).clips[0].world()
    ang = 2 * np.degrees(np.arccos(np.clip(np.abs(m[:, 1, 0]), 0, 1)))
    # x(s) = 1.5 s - 1.5 s^2 + s^3 (time), y(s) = 90 (3 s^2 - 2 s^3); at t=0.25 solve for s
    roots = np.roots([1, -1.5, 1.5, -0.25])
    s = roots[np.abs(roots.imag) < 1e-9].real[0]
    np.testing.assert_allclose(ang, [90 * (3 * s**2 - 2 * s**3), 45, 90], atol=1e-4)


def test_matrix_channel_and_animation_clips(tmp_path):
    # a full matrix channel on a matrix node, and two clips over parts of the time line
    extra = '<node id="n2" sid="b2" type="JOINT"><matrix sid="m">1 0 0 0 0 1 0 1 0 0 1 0 0 0 0 1</matrix></node>'
    p = make(tmp_path, extra=extra)
    mat = "1 0 0 0 0 1 0 1 0 0 1 0 0 0 0 1  1 0 0 2 0 1 0 1 0 0 1 0 0 0 0 1"
    anim = f"""<animation id="m"><source id="m-in"><float_array id="m-in-a" count="2">0 2</float_array>
      <technique_common><accessor source="#m-in-a" count="2" stride="1"/></technique_common></source>
      <source id="m-out"><float_array id="m-out-a" count="32">{mat}</float_array>
      <technique_common><accessor source="#m-out-a" count="2" stride="16"/></technique_common></source>
      <sampler id="m-s"><input semantic="INPUT" source="#m-in"/><input semantic="OUTPUT" source="#m-out"/></sampler>
      <channel source="#m-s" target="n2/m"/></animation></library_animations>
    <library_animation_clips><animation_clip id="first" name="first" start="0" end="1">
      <instance_animation url="#a"/></animation_clip>
      <animation_clip id="second" name="second"><instance_animation url="#m"/></animation_clip>
    </library_animation_clips>"""
    p.write_text(p.read_text().replace("</library_animations>", anim))
    res = read_collada(p, fps=2.0)
    assert [c.clip_name for c in res.clips] == ["first", "second"]
    assert res.clips[0].motion.num_frames == 3 and res.clips[1].motion.num_frames == 5
    _, pos = res.clips[1].world()
    b2 = res.assets[0].meta["joint_nodes"].index("n2")
    np.testing.assert_allclose(pos[:, b2, 0], [1, 1.5, 2, 2.5, 3], atol=1e-6)  # b1 at x=1 plus the lerped x


def test_nested_animation_reads_like_a_flat_one(tmp_path):
    flat = read_collada(make(tmp_path, "flat.dae"), sample_times=[0.5, 1.5]).clips[0]
    p = make(tmp_path, "nested.dae")
    text = p.read_text().replace('<animation id="a">', '<animation id="outer"><animation id="a">')
    p.write_text(text.replace("</animation></library_animations>", "</animation></animation></library_animations>"))
    nested = read_collada(p, sample_times=[0.5, 1.5]).clips[0]
    np.testing.assert_allclose(nested.world()[0], flat.world()[0], atol=1e-9)
    assert nested.clip_name == "outer" and abs(flat.world()[0][0, 1, 0]) < 0.99  # it moves


def test_no_animation_gives_a_rest_clip(tmp_path):
    p = make(tmp_path)
    text = p.read_text()
    p.write_text(text[: text.index("<library_animations>")] + text[text.index("<library_controllers>") :])
    res = read_collada(p)
    assert len(res.clips) == 1 and res.clips[0].meta["rest_pose"] and res.clips[0].motion.num_frames == 1
    assert any("no animation" in w for w in res.warnings)


# ---- bad inputs: each one clear failure ----


def test_empty_file(tmp_path):
    p = tmp_path / "e.dae"
    p.write_bytes(b"")
    fails(p, "empty_file")


@pytest.mark.parametrize("data", [b"\x00\x01garbage\xff" * 50, b"<COLLADA><unclosed>", b"<model/>"])
def test_garbage_and_not_collada(tmp_path, data):
    p = tmp_path / "g.dae"
    p.write_bytes(data)
    fails(p, "parse_error")


def test_entity_bomb_and_external_entity_are_refused(tmp_path):
    bomb = (
        '<?xml version="1.0"?><!DOCTYPE COLLADA [<!ENTITY a "aaaaaaaaaa">'
        + "".join(f'<!ENTITY {c} "{("&" + p + ";") * 10}">' for p, c in zip("abcdefgh", "bcdefghi", strict=True))
        + "]><COLLADA><asset><up_axis>&i;</up_axis></asset></COLLADA>"
    )
    p = tmp_path / "bomb.dae"
    p.write_text(bomb)
    fails(p, "unsafe_xml")
    ext = '<?xml version="1.0"?><!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]><COLLADA>&e;</COLLADA>'
    p.write_text(ext)
    fails(p, "unsafe_xml")
    p.write_bytes(ext.encode("utf-16"))  # not hidden by another encoding
    fails(p, "unsafe_xml")


def test_parameter_entity_and_external_dtd_are_refused_and_bare_doctype_is_read(tmp_path):
    """defusedxml refuses every entity declaration (parameter entities too) and external DTD subsets; a bare
    DOCTYPE declares nothing and the document is read as usual."""
    p = tmp_path / "pe.dae"
    p.write_text('<?xml version="1.0"?><!DOCTYPE x [<!ENTITY % p SYSTEM "file:///etc/passwd"> %p;]><COLLADA/>')
    fails(p, "unsafe_xml")
    p.write_text('<?xml version="1.0"?><!DOCTYPE x [<!ENTITY  lol "lol">]><COLLADA/>')  # spaces do not hide it
    fails(p, "unsafe_xml")
    good = make(tmp_path).read_text()
    head, rest = good.split("?>", 1) if good.startswith("<?xml") else ("", good)
    bare = tmp_path / "bare.dae"
    bare.write_text((head + "?>" if head else "") + "<!DOCTYPE COLLADA>" + rest)
    res = read_collada(bare)
    assert res.clips and res.clips[0].skeleton.num_joints == read_collada(make(tmp_path)).clips[0].skeleton.num_joints


def test_cyclic_instance_node(tmp_path):
    fails(make(tmp_path, extra='<instance_node url="#n0"/>'), "cyclic_hierarchy")


@pytest.mark.parametrize("change", [dict(controller="#missing"), dict(joint1="nobody"), dict(target="n1/rz.BOGUS")])
def test_dangling_references(tmp_path, change):
    fails(make(tmp_path, **change), "bad_reference")


@pytest.mark.parametrize("angle", ["NaN", "inf"])
def test_non_finite_keyframe(tmp_path, angle):
    fails(make(tmp_path, angle=angle), "non_finite")


@pytest.mark.parametrize("uri", ["../../secret.png", "/etc/passwd", "file:///C:/textures/a.png"])
def test_image_outside_folder(tmp_path, uri):
    fails(make(tmp_path, image=uri), "uri_escape")


def test_neither_skin_nor_animation(tmp_path):
    p = make(tmp_path)
    text = p.read_text()
    text = text[: text.index("<library_animations>")] + text[text.index("<library_visual_scenes>") :]
    p.write_text(text.replace('<instance_controller url="#c"><skeleton>#n0</skeleton></instance_controller>', ""))
    fails(p, "no_skeleton")


def test_limits(tmp_path):
    fails(make(tmp_path), "too_large", limits=Limits(max_joints=1))
    fails(make(tmp_path), "too_large", limits=Limits(max_file_bytes=100))
    fails(make(tmp_path), "too_large", fps=1000.0, limits=Limits(max_frames=10))


def test_dispatch_gives_the_same_error(tmp_path):
    with pytest.raises(IngestError) as e:
        read_file(make(tmp_path, angle="NaN"))
    assert e.value.reason == "non_finite"


def test_random_corruptions_only_raise_ingest_error(tmp_path):
    good = make(tmp_path).read_bytes()
    rng = np.random.default_rng(0)
    for k in range(60):
        data = bytearray(good)
        for i in rng.integers(0, len(data), size=int(rng.integers(1, 8))):
            data[i] = int(rng.integers(32, 127))
        p = tmp_path / f"c{k}.dae"
        p.write_bytes(bytes(data))
        try:
            read_collada(p)
        except IngestError:
            pass

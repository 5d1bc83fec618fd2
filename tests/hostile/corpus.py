"""A standing corpus of hostile input files, generated (never committed): one :class:`Case` per attack.

Each case writes its files into its own folder and names the reason codes an ingest may answer with. Every
case folder sits next to a canary file (``CANARY``, outside the case's folder) whose bytes must never reach a
table: cases that try to read outside their folder point at it by absolute path, ``..``, ``file://`` URL or
symbolic link. :func:`cases` lists them all; the tests in this package run each under a memory and time
ceiling and check its reason and the canary.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import struct
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..readers.gltf_fixtures import FLOAT, GltfBuilder, quat_xyzw, skinned_chain, two_bone
from ..readers.npz_fixtures import npz_arrays
from .blend_fixtures import classic_blend

CANARY = "canary.bin"
#: the canary's bytes: float32 values no real asset holds, so a leak shows in any float table too
CANARY_VALUES = np.full(4096, 7654.321, dtype=np.float32)


@dataclass(frozen=True)
class Case:
    """One hostile input: ``make(folder) -> the file to ingest``; ``reasons``: the acceptable reason codes
    (``"ok"``: the file may also ingest, as long as nothing leaks and the ceilings hold)."""

    name: str
    fmt: str
    make: Callable[[Path], Path]
    reasons: frozenset[str]
    blender: bool = False


CASES: list[Case] = []


def case(name: str, fmt: str, *reasons: str, blender: bool = False):
    def register(fn):
        CASES.append(Case(name, fmt, fn, frozenset(reasons), blender))
        return fn

    return register


def write_canary(root: Path) -> Path:
    p = root / CANARY
    p.write_bytes(CANARY_VALUES.tobytes())
    return p


def canary_of(folder: Path) -> Path:
    return (folder.parent / CANARY).resolve()


# ------------------------------------------------------------------------------------------------ glTF / GLB
def _glb_good(folder: Path, name: str = "a.glb") -> Path:
    return skinned_chain(3).save_glb(folder / name)


def _gltf_doc(b: GltfBuilder, folder: Path, mutate, name: str = "a.gltf") -> Path:
    p = b.save_gltf(folder / name)
    doc = json.loads(p.read_text())
    mutate(doc)
    p.write_text(json.dumps(doc))
    return p


@case("gltf_empty", "gltf", "empty_file")
def _(f):
    (f / "a.gltf").write_bytes(b"")
    return f / "a.gltf"


@case("glb_garbage", "glb", "parse_error", "truncated")
def _(f):
    (f / "a.glb").write_bytes(os.urandom(4096))
    return f / "a.glb"


for _cut in (11, 40, 300):

    @case(f"glb_truncated_{_cut}", "glb", "truncated", "parse_error")
    def _(f, cut=_cut):
        p = _glb_good(f)
        p.write_bytes(p.read_bytes()[:cut])
        return p


@case("gltf_truncated_json", "gltf", "parse_error", "truncated")
def _(f):
    p = skinned_chain(3).save_gltf(f / "a.gltf")
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    return p


@case("gltf_json_list", "gltf", "parse_error")
def _(f):
    (f / "a.gltf").write_text("[1, 2, 3]")
    return f / "a.gltf"


@case("gltf_json_deep_nesting", "gltf", "parse_error")
def _(f):
    (f / "a.gltf").write_text('{"asset": ' + "[" * 200_000 + "]" * 200_000 + "}")
    return f / "a.gltf"


@case("gltf_not_utf8", "gltf", "parse_error")
def _(f):
    (f / "a.gltf").write_bytes(b'{"asset": {"version": "2.0", "generator": "\xff\xfe"}}')
    return f / "a.gltf"


@case("gltf_zero_filled_accessor_count", "gltf", "too_large")
def _(f):
    """A 5 KB document whose weights accessor has no bufferView and a count of 5e7: 800 MB of zeros."""

    def huge(d):
        a = d["accessors"][d["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"]]
        a.pop("bufferView", None)
        a.pop("byteOffset", None)
        a["count"] = 50_000_000

    return _gltf_doc(skinned_chain(3), f, huge)


@case("gltf_cyclic_nodes", "gltf", "cyclic_hierarchy")
def _(f):
    return _gltf_doc(two_bone(), f, lambda d: d["nodes"][1].setdefault("children", []).append(0))


@case("gltf_two_parents", "gltf", "multiple_parents")
def _(f):
    b = two_bone()
    third = b.node(name="other")
    b.child(third, 1)
    b.doc["scenes"][0]["nodes"].append(third)
    return b.save_gltf(f / "a.gltf")


@case("gltf_child_out_of_range", "gltf", "bad_reference", "parse_error")
def _(f):
    return _gltf_doc(two_bone(), f, lambda d: d["nodes"][0]["children"].append(99))


def _escape_buffer(uri_of: Callable[[Path], str]):
    def make(f):
        b = skinned_chain(3)
        p = b.save_gltf(f / "a.gltf", bin_name="a.bin")
        doc = json.loads(p.read_text())
        doc["buffers"].append({"uri": uri_of(f), "byteLength": CANARY_VALUES.nbytes})
        doc["bufferViews"].append({"buffer": 1, "byteOffset": 0, "byteLength": 48})
        doc["accessors"].append(
            {"bufferView": len(doc["bufferViews"]) - 1, "componentType": FLOAT, "count": 4, "type": "VEC3"}
        )
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = len(doc["accessors"]) - 1
        p.write_text(json.dumps(doc))
        return p

    return make


for _label, _uri in {
    "absolute": lambda f: str(canary_of(f)),
    "dotdot": lambda f: f"../{CANARY}",
    "file_url": lambda f: canary_of(f).as_uri(),
    "http_url": lambda f: "http://127.0.0.1:9/a.bin",
    "encoded_dotdot": lambda f: f"%2e%2e/{CANARY}",
}.items():
    case(f"gltf_buffer_uri_{_label}", "gltf", "uri_escape")(_escape_buffer(_uri))


@case("gltf_buffer_symlink_out", "gltf", "uri_escape", "ok")
def _(f):
    (f / "a.bin").symlink_to(canary_of(f))
    b = skinned_chain(3)
    p = b.save_gltf(f / "a.gltf", bin_name="real.bin")
    doc = json.loads(p.read_text())
    doc["buffers"][0]["uri"] = "a.bin"
    p.write_text(json.dumps(doc))
    return p


@case("gltf_image_uri_outside", "gltf", "uri_escape", "ok")
def _(f):
    def mutate(d):
        d["images"] = [{"uri": str(canary_of(f))}]
        d["textures"] = [{"source": 0}]
        d["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        d["meshes"][0]["primitives"][0]["material"] = 0

    return _gltf_doc(skinned_chain(3), f, mutate)


@case("gltf_accessor_past_buffer", "gltf", "buffer_overrun")
def _(f):
    return _gltf_doc(skinned_chain(3), f, lambda d: d["accessors"][0].update(count=10_000_000))


@case("gltf_view_past_buffer", "gltf", "buffer_overrun")
def _(f):
    return _gltf_doc(skinned_chain(3), f, lambda d: d["bufferViews"][0].update(byteLength=1 << 40))


@case("gltf_sparse_count_huge", "gltf", "buffer_overrun", "too_large", "parse_error")
def _(f):
    def mutate(d):
        d["accessors"][0]["sparse"] = {
            "count": 50_000_000,
            "indices": {"bufferView": 0, "componentType": 5125},
            "values": {"bufferView": 0},
        }

    return _gltf_doc(skinned_chain(3), f, mutate)


@case("gltf_input_accessor_without_view", "gltf", "too_large", "bad_animation")
def _(f):
    """1.3 KB asking for a 5e7-key timeline of zeros (3.5 GB in the issue's run)."""

    def mutate(d):
        sampler = d["animations"][0]["samplers"][0]
        d["accessors"].append({"componentType": FLOAT, "count": 50_000_000, "type": "SCALAR", "min": [0], "max": [1]})
        sampler["input"] = len(d["accessors"]) - 1

    return _gltf_doc(two_bone(), f, mutate)


@case("gltf_long_timeline_many_joints", "gltf", "too_large")
def _(f):
    """1000 joints, keys at 0 s and 3599 s: 108k frames x 1000 joints of matrices (14 GB unbounded)."""
    b = GltfBuilder()
    nodes = [b.node(name=f"j{k}", translation=[0.0, 0.1, 0.0]) for k in range(1000)]
    for a, c in zip(nodes[:-1], nodes[1:], strict=True):
        b.child(a, c)
    b.scene([nodes[0]])
    b.animation([(nodes[-1], "rotation", [0.0, 3599.0], [quat_xyzw([0, 1, 0], 0), quat_xyzw([0, 1, 0], 1)], "LINEAR")])
    return b.save_gltf(f / "a.gltf")


@case("gltf_deep_chain_over_skin", "gltf", "too_large", "ok")
def _(f):
    """A 20k-deep node chain above a 512-joint skin: hierarchy walks must stay linear."""
    b = GltfBuilder()
    chain = [b.node(name=f"c{k}") for k in range(20_000)]
    for a, c in zip(chain[:-1], chain[1:], strict=True):
        b.child(a, c)
    joints = [b.node(name=f"j{k}", translation=[0.0, 0.01, 0.0]) for k in range(512)]
    b.child(chain[-1], joints[0])
    for a, c in zip(joints[:-1], joints[1:], strict=True):
        b.child(a, c)
    pos = np.zeros((3, 3))
    pos[1, 0] = pos[2, 1] = 1.0
    b.skinned_mesh(joints, pos, np.eye(4)[[0, 0, 0]], np.zeros((3, 4), int), indices=np.arange(3))
    b.scene([chain[0], len(b.doc["nodes"]) - 1])
    b.animation([(joints[0], "rotation", [0.0, 1.0], [quat_xyzw([0, 1, 0], 0), quat_xyzw([0, 1, 0], 1)], "LINEAR")])
    return b.save_gltf(f / "a.gltf")


@case("gltf_nan_keyframe", "gltf", "non_finite")
def _(f):
    return two_bone(values=[[0, 0, 0, 1.0], [float("nan"), 0, 0, 1.0]]).save_gltf(f / "a.gltf")


@case("gltf_inf_node_transform", "gltf", "non_finite", "parse_error")
def _(f):
    return _gltf_doc(two_bone(), f, lambda d: d["nodes"][1].update(translation=[1e999, 0, 0]))


@case("gltf_skin_joint_out_of_range", "gltf", "bad_reference", "bad_skin", "parse_error")
def _(f):
    return _gltf_doc(skinned_chain(3), f, lambda d: d["skins"][0]["joints"].append(500))


@case("gltf_no_skin_no_animation", "gltf", "no_skeleton")
def _(f):
    b = GltfBuilder()
    b.scene([b.node(name="lonely")])
    return b.save_gltf(f / "a.gltf")


@case("glb_chunk_length_overflow", "glb", "truncated", "parse_error")
def _(f):
    p = _glb_good(f)
    raw = bytearray(p.read_bytes())
    raw[12:16] = struct.pack("<I", 0xFFFFFFF0)
    p.write_bytes(bytes(raw))
    return p


@case("glb_total_length_lies", "glb", "truncated", "parse_error", "ok")
def _(f):
    p = _glb_good(f)
    raw = bytearray(p.read_bytes())
    raw[8:12] = struct.pack("<I", 1 << 31)
    p.write_bytes(bytes(raw))
    return p


# ------------------------------------------------------------------------------------------------------- BVH
BVH_HEAD = (
    "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
)


def _bvh(f: Path, text: str) -> Path:
    (f / "a.bvh").write_text(text)
    return f / "a.bvh"


@case("bvh_empty", "bvh", "empty_file")
def _(f):
    (f / "a.bvh").write_bytes(b"")
    return f / "a.bvh"


@case("bvh_garbage", "bvh", "parse_error", "truncated")
def _(f):
    (f / "a.bvh").write_bytes(os.urandom(2048))
    return f / "a.bvh"


@case("bvh_flat_2000_joints_long_frame_time", "bvh", "too_large")
def _(f):
    """2,000 joints under the root and two rows of Frame Time 1799 s (a 30 fps grid of 108M joint-frames)."""
    joints = "".join(
        f" JOINT j{k}\n {{\n  OFFSET 0 1 0\n  CHANNELS 3 Zrotation Yrotation Xrotation\n"
        "  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n"
        for k in range(2000)
    )
    row = " ".join(["0"] * (6 + 3 * 2000))
    return _bvh(f, BVH_HEAD + joints + f"}}\nMOTION\nFrames: 2\nFrame Time: 1799\n{row}\n{row}\n")


@case("bvh_frame_time_zero", "bvh", "parse_error", "bad_fps", "invalid_data")
def _(f):
    return _bvh(f, BVH_HEAD + " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0\n0 0 0 0 0 0\n")


@case("bvh_negative_frame_time", "bvh", "parse_error", "bad_fps", "invalid_data")
def _(f):
    return _bvh(f, BVH_HEAD + " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: -1\n0 0 0 0 0 0\n")


@case("bvh_huge_frame_count_header", "bvh", "ok", "truncated", "parse_error")
def _(f):
    rows = "\n".join(["0 0 0 0 0 0"] * 3)
    return _bvh(
        f,
        BVH_HEAD + " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 999999999999\n"
        f"Frame Time: 0.0333\n{rows}\n",
    )


@case("bvh_nan_values", "bvh", "non_finite")
def _(f):
    return _bvh(
        f,
        BVH_HEAD + " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333\n"
        "0 0 0 0 0 0\nnan 0 0 0 0 0\n",
    )


@case("bvh_deep_nesting", "bvh", "too_large", "ok", "parse_error")
def _(f):
    depth = 5000
    text = BVH_HEAD + "".join(
        f"{' ' * 0}JOINT j{k}\n{{\n OFFSET 0 0.01 0\n CHANNELS 3 Zrotation Yrotation Xrotation\n" for k in range(depth)
    )
    text += " End Site\n {\n OFFSET 0 1 0\n }\n" + "}\n" * (depth + 1)
    row = " ".join(["0"] * (6 + 3 * depth))
    return _bvh(f, text + f"MOTION\nFrames: 1\nFrame Time: 0.0333\n{row}\n")


@case("bvh_unknown_channel", "bvh", "parse_error")
def _(f):
    return _bvh(
        f,
        BVH_HEAD.replace("Xrotation\n", "Wrotation\n") + " End Site\n {\n  OFFSET 0 1 0\n }\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 0.0333\n0 0 0 0 0 0\n",
    )


# --------------------------------------------------------------------------------------------------- Collada
def _dae(f: Path, body: str, doctype: str = "") -> Path:
    text = (
        f'<?xml version="1.0"?>{doctype}<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" '
        f'version="1.4.1">{body}</COLLADA>'
    )
    (f / "a.dae").write_text(text)
    return f / "a.dae"


@case("dae_entity_bomb", "dae", "unsafe_xml", "parse_error")
def _(f):
    ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + k)} "&{chr(97 + k)};' * 10 + '">' for k in range(8)
    )
    return _dae(f, "<asset><title>&i;</title></asset>", f"<!DOCTYPE COLLADA [{ents}]>")


@case("dae_external_entity", "dae", "unsafe_xml", "parse_error")
def _(f):
    doctype = f'<!DOCTYPE COLLADA [<!ENTITY x SYSTEM "{canary_of(f).as_uri()}">]>'
    return _dae(f, "<asset><title>&x;</title></asset>", doctype)


@case("dae_external_dtd", "dae", "unsafe_xml", "parse_error", "no_skeleton")
def _(f):
    return _dae(f, "<asset/>", f'<!DOCTYPE COLLADA SYSTEM "{canary_of(f).as_uri()}">')


@case("dae_garbage", "dae", "parse_error")
def _(f):
    (f / "a.dae").write_bytes(b"<COLLADA" + os.urandom(1024))
    return f / "a.dae"


@case("dae_nested_nodes_60k", "dae", "too_large", "ok", "no_skeleton", "no_animation")
def _(f):
    """60k nested nodes (3.2 MB): the walks over the scene must stay linear."""
    n = 60_000
    nodes = "".join(f'<node id="n{k}">' for k in range(n)) + "</node>" * n
    return _dae(
        f,
        f'<library_visual_scenes><visual_scene id="s">{nodes}</visual_scene></library_visual_scenes>'
        '<scene><instance_visual_scene url="#s"/></scene>',
    )


@case("dae_cyclic_instance_node", "dae", "cyclic_hierarchy")
def _(f):
    return _dae(
        f,
        '<library_nodes><node id="a"><instance_node url="#b"/></node><node id="b">'
        '<instance_node url="#a"/></node></library_nodes><library_visual_scenes><visual_scene id="s">'
        '<node id="r"><instance_node url="#a"/></node></visual_scene></library_visual_scenes>'
        '<scene><instance_visual_scene url="#s"/></scene>',
    )


@case("dae_instance_fan_out", "dae", "too_large", "cyclic_hierarchy", "no_skeleton", "no_animation")
def _(f):
    """Each library node instances the next one ten times: 10^8 expanded nodes from a few lines."""
    lib = "".join(f'<node id="l{k}">' + f'<instance_node url="#l{k + 1}"/>' * 10 + "</node>" for k in range(8))
    lib += '<node id="l8"/>'
    return _dae(
        f,
        f'<library_nodes>{lib}</library_nodes><library_visual_scenes><visual_scene id="s">'
        '<node id="r"><instance_node url="#l0"/></node></visual_scene></library_visual_scenes>'
        '<scene><instance_visual_scene url="#s"/></scene>',
    )


# ------------------------------------------------------------------------------------------------------- USD
@case("usd_empty", "usda", "empty_file")
def _(f):
    (f / "a.usda").write_bytes(b"")
    return f / "a.usda"


@case("usd_garbage_usdc", "usdc", "parse_error")
def _(f):
    (f / "a.usdc").write_bytes(b"PXR-USDC" + os.urandom(4096))
    return f / "a.usdc"


@case("usd_sublayer_outside", "usda", "uri_escape", "layer_escape", "parse_error")
def _(f):
    (f / "a.usda").write_text(f"#usda 1.0\n(\n    subLayers = [@{canary_of(f)}@]\n)\n")
    return f / "a.usda"


@case("usd_reference_dotdot", "usda", "uri_escape", "layer_escape", "parse_error")
def _(f):
    (f / "a.usda").write_text(f'#usda 1.0\ndef Xform "x" (\n    references = @../{CANARY}@\n)\n{{\n}}\n')
    return f / "a.usda"


@case("usd_payload_absolute", "usda", "uri_escape", "layer_escape", "parse_error")
def _(f):
    (f / "a.usda").write_text(f'#usda 1.0\ndef Xform "x" (\n    payload = @{canary_of(f)}@\n)\n{{\n}}\n')
    return f / "a.usda"


@case("usd_no_skeleton", "usda", "no_skeleton")
def _(f):
    (f / "a.usda").write_text('#usda 1.0\ndef Xform "x"\n{\n}\n')
    return f / "a.usda"


# ------------------------------------------------------------------------------------------------------- npz
def _npz_with(f: Path, member: str, payload: bytes) -> Path:
    good = io.BytesIO()
    np.savez(good, **{k: v for k, v in npz_arrays(0).items() if v is not None})
    p = f / "raw_data.npz"
    p.write_bytes(good.getvalue())
    header = "{'descr': '|O', 'fortran_order': False, 'shape': (), }"
    header += " " * (-(10 + len(header) + 1) % 64) + "\n"
    npy = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + payload
    with zipfile.ZipFile(p, "a") as zf:
        zf.writestr(member, npy)
    return p


class _Reduce:
    def __init__(self, call):
        self.call = call

    def __reduce__(self):
        return self.call


for _label, _call in {
    "os_system": (os.system, ("true",)),
    "bytearray_8gib": (bytearray, (1 << 33,)),
    "list_range": (list, (range(300_000_000),)),
    "eval": (eval, ("1",)),
    "open_canary": (open, ("canary.bin",)),
}.items():
    case(f"npz_pickle_{_label}", "npz", "unsafe_pickle")(
        lambda f, c=_call: _npz_with(f, "texture_slot.npy", pickle.dumps(_Reduce(c), protocol=3))
    )


@case("npz_garbage_zip", "npz", "parse_error")
def _(f):
    (f / "raw_data.npz").write_bytes(b"PK\x03\x04" + os.urandom(512))
    return f / "raw_data.npz"


@case("npz_zip_bomb_member", "npz", "too_large", "parse_error")
def _(f):
    """A member that inflates from about a megabyte to 1 GiB, claiming a 4 GiB array."""
    p = f / "raw_data.npz"
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("vertices.npy", "w", force_zip64=True) as m:
            header = "{'descr': '<f4', 'fortran_order': False, 'shape': (357913941, 3), }"
            header += " " * (-(10 + len(header) + 1) % 64) + "\n"
            m.write(b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode())
            block = bytes(1 << 20)
            for _ in range(1024):
                m.write(block)
    return p


@case("npz_empty", "npz", "empty_file")
def _(f):
    (f / "raw_data.npz").write_bytes(b"")
    return f / "raw_data.npz"


# ------------------------------------------------------------------------------------------ FBX and .blend
@case("fbx_garbage", "fbx", "unsupported_format", "parse_error", "truncated")
def _(f):
    (f / "a.fbx").write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + os.urandom(2048))
    return f / "a.fbx"


@case("fbx_empty", "fbx", "empty_file")
def _(f):
    (f / "a.fbx").write_bytes(b"")
    return f / "a.fbx"


@case("blend_garbage", "blend", "unsupported_format", "parse_error", "truncated", "import_failed", blender=True)
def _(f):
    (f / "a.blend").write_bytes(b"BLENDER-v300" + os.urandom(2048))
    return f / "a.blend"


# .blend containers, refused by the main process's container check before any Blender worker starts
def _blend(f: Path, data: bytes) -> Path:
    (f / "a.blend").write_bytes(data)
    return f / "a.blend"


for _label, _lib in {"dotdot": f"//../{CANARY}", "backslash": f"//..\\{CANARY}", "absolute": None}.items():
    case(f"blend_library_{_label}", "blend", "uri_escape", blender=True)(
        lambda f, lib=_lib: _blend(f, classic_blend([lib or str(canary_of(f))]))
    )


@case("blend_library_gzip_big_endian_32bit", "blend", "uri_escape", blender=True)
def _(f):
    import gzip

    return _blend(f, gzip.compress(classic_blend([f"//../{CANARY}"], pointer_size=4, little=False)))


@case("blend_library_symlink_inside", "blend", "uri_escape", blender=True)
def _(f):
    (f / "lib.blend").symlink_to(canary_of(f))
    return _blend(f, classic_blend(["//lib.blend"]))


@case("blend_library_nested", "blend", "uri_escape", blender=True)
def _(f):
    (f / "lib.blend").write_bytes(classic_blend([f"//../{CANARY}"]))
    return _blend(f, classic_blend(["//lib.blend"]))


@case("blend_truncated", "blend", "truncated", blender=True)
def _(f):
    good = classic_blend(["//lib.blend"])
    return _blend(f, good[: len(good) - 100])


@case("blend_oversized_block", "blend", "truncated", blender=True)
def _(f):
    data = bytearray(classic_blend([]))
    struct.pack_into("<i", data, 16, 0x7FFF_FFFF)
    return _blend(f, bytes(data))


@case("blend_zstd_garbage", "blend", "parse_error", "truncated", blender=True)
def _(f):
    return _blend(f, b"\x28\xb5\x2f\xfd" + os.urandom(1024))


@case("blend_library_struct_mismatch", "blend", "parse_error", blender=True)
def _(f):
    data = bytearray(classic_blend([f"//../{CANARY}"]))
    struct.pack_into("<i", data, data.index(b"LI\0\0") + 16, 9)  # the LI block names a struct that is not there
    return _blend(f, bytes(data))


def cases(include_blender: bool = True) -> list[Case]:
    """Every case, in a stable order (Blender-read ones optionally left out)."""
    return [c for c in CASES if include_blender or not c.blender]

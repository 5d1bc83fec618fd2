"""Untrusted glTF input: each bad file is one IngestError with the right reason, naming the file."""

from __future__ import annotations

import builtins
import io
import json
import pathlib

import numpy as np
import pytest

from mobjaverse.readers import read_file
from mobjaverse.readers.base import IngestError, Limits
from mobjaverse.readers.gltf import read_gltf

from .gltf_fixtures import GltfBuilder, skinned_chain, two_bone


def fails(path, reason: str, **kw) -> IngestError:
    with pytest.raises(IngestError) as info:
        read_gltf(path, **kw)
    e = info.value
    assert e.reason == reason, f"expected {reason}, got {e.reason}: {e.message}"
    assert e.path == str(path) and str(path) in str(e)
    return e


@pytest.fixture
def good(tmp_path):
    """A valid file read after each bad one, to show nothing else broke."""
    p = skinned_chain(3).save_glb(tmp_path / "good.glb")
    yield p
    assert len(read_gltf(p).clips) == 1


def test_empty_file(tmp_path, good):
    for name in ("e.glb", "e.gltf"):
        (tmp_path / name).write_bytes(b"")
        fails(tmp_path / name, "empty_file")


@pytest.mark.parametrize("cut", [5, 15, 40, 0.5, 0.9])
def test_truncated_glb(tmp_path, good, cut):
    data = good.read_bytes()
    n = cut if isinstance(cut, int) else int(len(data) * cut)
    p = tmp_path / "cut.glb"
    p.write_bytes(data[:n])
    fails(p, "truncated")


def test_truncated_gltf_json(tmp_path, good):
    text = skinned_chain(3).save_gltf(tmp_path / "full.gltf").read_text()
    p = tmp_path / "cut.gltf"
    p.write_text(text[: len(text) // 2])
    fails(p, "truncated")


def test_external_buffer_shorter_than_declared(tmp_path, good):
    p = skinned_chain(3).save_gltf(tmp_path / "ext.gltf", bin_name="ext.bin")
    b = (tmp_path / "ext.bin").read_bytes()
    (tmp_path / "ext.bin").write_bytes(b[: len(b) // 3])
    fails(p, "truncated")


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_garbage_bytes(tmp_path, good, suffix):
    p = tmp_path / f"garbage{suffix}"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    fails(p, "parse_error")


def test_json_that_is_not_gltf(tmp_path, good):
    for k, doc in enumerate(([1, 2, 3], {"nodes": []}, {"asset": {"version": "2.0"}, "nodes": 5})):
        p = tmp_path / f"j{k}.gltf"
        p.write_text(json.dumps(doc))
        fails(p, "parse_error")
    p = tmp_path / "v1.gltf"
    p.write_text(json.dumps({"asset": {"version": "1.0"}}))
    fails(p, "unsupported_format")


def test_cyclic_node_graph(tmp_path, good):
    b = two_bone()
    b.child(1, 0)  # tip -> root -> tip
    fails(b.save_gltf(tmp_path / "cycle.gltf"), "cyclic_hierarchy")
    b = two_bone()
    b.child(1, 1)
    fails(b.save_gltf(tmp_path / "self.gltf"), "cyclic_hierarchy")
    b = two_bone()  # a longer loop that is not reachable from the scene
    x, y, z = b.node(name="x"), b.node(name="y"), b.node(name="z")
    b.child(x, y), b.child(y, z), b.child(z, x)
    fails(b.save_glb(tmp_path / "loop.glb"), "cyclic_hierarchy")


def test_node_with_two_parents(tmp_path, good):
    b = two_bone()
    other = b.node(name="other")
    b.child(other, 1)
    fails(b.save_gltf(tmp_path / "two.gltf"), "multiple_parents")


def test_child_index_out_of_range(tmp_path, good):
    b = two_bone()
    b.child(0, 99)
    fails(b.save_gltf(tmp_path / "ref.gltf"), "bad_reference")


@pytest.mark.parametrize(
    "uri",
    [
        "../outside.bin",
        "sub/../../outside.bin",
        "/etc/passwd",
        "file:///etc/passwd",
        "http://example.com/x.bin",
        "C:/x.bin",
    ],
)
def test_buffer_uri_outside_folder_is_never_opened(tmp_path, good, monkeypatch, uri):
    inner = tmp_path / "asset"
    inner.mkdir()
    outside = (tmp_path / "outside.bin").resolve()
    outside.write_bytes(b"\0" * 4096)
    p = skinned_chain(3).save_gltf(inner / "esc.gltf")
    doc = json.loads(p.read_text())
    doc["buffers"][0]["uri"] = uri
    p.write_text(json.dumps(doc))
    opened = []
    real_open, real_read = builtins.open, pathlib.Path.read_bytes

    def spy_open(file, *a, **k):
        opened.append(pathlib.Path(str(file)).resolve() if isinstance(file, (str, pathlib.Path)) else file)
        return real_open(file, *a, **k)

    def spy_read(self):
        opened.append(self.resolve())
        return real_read(self)

    monkeypatch.setattr(builtins, "open", spy_open)
    monkeypatch.setattr(io, "open", spy_open)
    monkeypatch.setattr(pathlib.Path, "read_bytes", spy_read)
    fails(p, "uri_escape")
    monkeypatch.undo()
    assert opened and outside not in opened and pathlib.Path("/etc/passwd") not in opened


def test_image_uri_outside_folder(tmp_path, good):
    b = skinned_chain(2)
    b.doc["images"] = [{"uri": "../../secret.png"}]
    b.doc["textures"] = [{"source": 0}]
    b.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    b.doc["meshes"][0]["primitives"][0]["material"] = 0
    fails(b.save_gltf(tmp_path / "img.gltf"), "uri_escape")


def test_accessor_count_far_beyond_buffer(tmp_path, good):
    b = skinned_chain(3)
    b.doc["accessors"][0]["count"] = 10**9  # the first accessor holds the inverse bind matrices
    fails(b.save_glb(tmp_path / "over.glb"), "buffer_overrun")
    b = skinned_chain(3)
    pos = b.doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    b.doc["accessors"][pos]["count"] = 2**31
    fails(b.save_gltf(tmp_path / "over.gltf"), "buffer_overrun")


def test_buffer_view_beyond_buffer(tmp_path, good):
    b = skinned_chain(3)
    b.doc["bufferViews"][1]["byteOffset"] = 10**8
    fails(b.save_glb(tmp_path / "view.glb"), "buffer_overrun")


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_keyframes(tmp_path, good, bad):
    v = [[0, 0, 0], [bad, 0, 0]]
    fails(two_bone("LINEAR", "translation", (0.0, 1.0), v).save_glb(tmp_path / "nan.glb"), "non_finite")
    fails(
        two_bone("LINEAR", "translation", (0.0, bad), [[0, 0, 0], [1, 0, 0]]).save_gltf(tmp_path / "t.gltf"),
        "non_finite",
    )


def test_nan_in_node_transform(tmp_path, good):
    b = two_bone()
    b.doc["nodes"][1]["translation"] = [float("nan"), 0, 0]
    p = tmp_path / "n.gltf"
    b.save_gltf(p)  # json.dumps writes NaN, which Python's json reads back
    fails(p, "non_finite")


def test_bad_sampler_output_count(tmp_path, good):
    fails(
        two_bone("LINEAR", "translation", (0.0, 1.0, 2.0), [[0, 0, 0], [1, 0, 0]]).save_glb(tmp_path / "o.glb"),
        "bad_animation",
    )


def test_neither_skin_nor_animation(tmp_path, good):
    b = GltfBuilder()
    b.scene([b.node(name="lonely")])
    fails(b.save_gltf(tmp_path / "static.gltf"), "no_skeleton")


def test_skin_joint_index_out_of_range(tmp_path, good):
    b = skinned_chain(2)
    b.doc["skins"][0]["joints"] = [0, 1, 50]
    fails(b.save_gltf(tmp_path / "j.gltf"), "bad_reference")


def test_limits(tmp_path, good):
    p = skinned_chain(4).save_glb(tmp_path / "big.glb")
    fails(p, "too_large", limits=Limits(max_joints=2))
    fails(p, "too_large", limits=Limits(max_frames=10), fps=30)
    fails(p, "too_large", limits=Limits(max_file_bytes=100))
    fails(p, "too_large", limits=Limits(max_vertices=3))


def test_dispatch_gives_the_same_error(tmp_path, good):
    p = tmp_path / "x.glb"
    p.write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00")
    with pytest.raises(IngestError) as info:
        read_file(p)
    assert info.value.reason == "truncated"


def test_random_corruptions_only_raise_ingest_error(tmp_path, good):
    """Flipped bytes anywhere in a GLB either still read or give an IngestError; nothing else escapes."""
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    reasons = set()
    for k in range(40):
        bad = bytearray(data)
        for pos in rng.integers(0, len(bad), rng.integers(1, 4)):
            bad[pos] = rng.integers(256)
        p = tmp_path / f"flip{k}.glb"
        p.write_bytes(bytes(bad))
        try:
            read_gltf(p)
        except IngestError as e:
            assert e.path == str(p)
            reasons.add(e.reason)
    assert reasons  # some corruptions must have been caught

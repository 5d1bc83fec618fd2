"""The fast paths of the native glTF reader against straightforward references.

Accessors are read straight from the buffer (strides, sparse substitution, normalised integers), each once;
channels that share key times are sampled in one batched call; rotation-times-scale matrices skip the SVD.
Each is compared here with the plain computation it replaces.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from mobjaverse import kinematics, quat, synthetic
from mobjaverse.readers.base import DEFAULT_LIMITS
from mobjaverse.readers.gltf_anim import Channel, sample_channels
from mobjaverse.readers.gltf_io import load_document


def _glb(path, doc: dict, blob: bytes):
    doc = {"asset": {"version": "2.0"}, **doc, "buffers": [{"byteLength": len(blob)}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    return path


def test_interleaved_sparse_and_normalised_accessors(tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(5, 3)).astype("<f4")
    uv = rng.integers(0, 65535, size=(5, 2)).astype("<u2")
    # one interleaved view: 12 bytes of position, 4 of uv per vertex (stride 16)
    inter = b"".join(pos[k].tobytes() + uv[k].tobytes() for k in range(5))
    idx = np.array([1, 3], "<u1").tobytes() + b"\0\0"
    vals = np.array([[9, 8, 7], [6, 5, 4]], "<f4").tobytes()
    blob = inter + idx + vals
    views = [
        {"buffer": 0, "byteOffset": 0, "byteLength": 80, "byteStride": 16},
        {"buffer": 0, "byteOffset": 80, "byteLength": 2},
        {"buffer": 0, "byteOffset": 84, "byteLength": 24},
    ]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": 5, "type": "VEC3"},
        {"bufferView": 0, "byteOffset": 12, "componentType": 5123, "count": 5, "type": "VEC2", "normalized": True},
        {
            "bufferView": 0,
            "componentType": 5126,
            "count": 5,
            "type": "VEC3",  # dense base plus two replaced rows
            "sparse": {"count": 2, "indices": {"bufferView": 1, "componentType": 5121}, "values": {"bufferView": 2}},
        },
        {
            "componentType": 5126,
            "count": 4,
            "type": "SCALAR",  # no bufferView: zeros, then sparse values
            "sparse": {"count": 2, "indices": {"bufferView": 1, "componentType": 5121}, "values": {"bufferView": 2}},
        },
    ]
    doc = load_document(_glb(tmp_path / "a.glb", {"bufferViews": views, "accessors": accessors}, blob), DEFAULT_LIMITS)
    np.testing.assert_array_equal(doc.accessor(0), pos.astype(np.float64))
    np.testing.assert_allclose(doc.accessor(1), uv / 65535.0)
    want = pos.astype(np.float64).copy()
    want[[1, 3]] = [[9, 8, 7], [6, 5, 4]]
    np.testing.assert_array_equal(doc.accessor(2), want)
    np.testing.assert_array_equal(doc.accessor(3)[:, 0], [0, 9, 0, 8])
    a = doc.accessor(0)
    assert doc.accessor(0) is a and not a.flags.writeable  # decoded once, shared read-only


@pytest.mark.parametrize("interp", ["LINEAR", "STEP", "CUBICSPLINE"])
@pytest.mark.parametrize("path", ["rotation", "translation"])
def test_batched_sampling_equals_per_channel_sampling(interp, path):
    rng = np.random.default_rng(1)
    times = np.sort(rng.uniform(0, 2, 7))
    c = 4 if path == "rotation" else 3
    shape = (7, 3, c) if interp == "CUBICSPLINE" else (7, c)
    chans = []
    for node in range(4):
        v = rng.normal(size=shape)
        if path == "rotation":
            v = quat.normalize(v)
        chans.append(Channel(node, path, interp, times, v, times_key=5))
    chans.append(
        Channel(
            9, path, interp, times[:3], rng.normal(size=(3, 3, c) if interp == "CUBICSPLINE" else (3, c)), times_key=6
        )
    )  # (other key times: sampled on its own)
    t = np.linspace(-0.5, 2.5, 40)
    for ch, got in zip(chans, sample_channels(chans, t), strict=True):
        np.testing.assert_allclose(got, ch.sample(t), atol=1e-12)


def test_orthonormalize_fast_path_and_fallback():
    rng = np.random.default_rng(2)
    r = quat.to_matrix(quat.normalize(rng.normal(size=(50, 4))))
    scaled = r * rng.uniform(0.1, 10, size=(50, 1, 3))  # columns scaled: R · S
    np.testing.assert_allclose(quat.orthonormalize(scaled), r, atol=1e-12)
    shear = r @ np.array([[1, 0.3, 0], [0, 1, 0], [0, 0, 1.0]])
    u, _, vt = np.linalg.svd(shear)
    np.testing.assert_allclose(quat.orthonormalize(shear), u @ vt, atol=1e-12)  # the SVD's polar factor
    flipped = r.copy()
    flipped[:, :, 2] *= -1
    out = quat.orthonormalize(flipped)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(out, -1, -2) @ out, np.broadcast_to(np.eye(3), out.shape), atol=1e-12)


def _reference_fk(parents, m, p, r, o):
    """The elastic FK equations joint by joint, frame by frame."""
    gm, gp = np.zeros(r.shape), np.zeros(o.shape)
    for t in range(r.shape[0]):
        for i, f in enumerate(parents):
            mf, pf = (np.array([1.0, 0, 0, 0]), np.zeros(3)) if f < 0 else (m[f], p[f])
            gmf, gpf = (np.array([1.0, 0, 0, 0]), np.zeros(3)) if f < 0 else (gm[t, f], gp[t, f])
            a = quat.mul(gmf, quat.conj(mf))
            gm[t, i] = quat.mul(a, quat.mul(m[i], r[t, i]))
            gp[t, i] = gpf + quat.rotate(a, (p[i] - pf) + quat.rotate(m[i], o[t, i]))
    return gm, gp


def test_level_fk_equals_the_equations_joint_by_joint():
    clip = synthetic.make_clip(3, 13, 6)
    s, mo = clip.skeleton, clip.motion
    m, p = quat.normalize(s.rest_rotations.astype(np.float64)), s.rest_positions.astype(np.float64)
    r, o = quat.normalize(mo.rotations.astype(np.float64)), mo.offsets.astype(np.float64) + 0.01  # unit in float64
    want = _reference_fk(s.parents, m, p, r, o)
    got = kinematics.forward(s.parents, m, p, r, o)
    np.testing.assert_allclose(got[0], want[0], atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], atol=1e-12)
    batched = kinematics.forward(s.parents, m, p, np.stack([r, r[::-1]]), np.stack([o, o[::-1]]))  # leading dims
    np.testing.assert_allclose(batched[1][1], got[1][::-1], atol=1e-12)
    rigid = kinematics.forward(s.parents, m, p, r)
    np.testing.assert_allclose(rigid[1], _reference_fk(s.parents, m, p, r, np.zeros_like(o))[1], atol=1e-12)

"""Write a clip (and optionally its asset's mesh, skin and materials) as glTF 2.0: ``.gltf`` (embedded) or ``.glb``.

One node per joint carries the rest local transform (``m_f⁻¹ m_i``, ``m_f⁻¹ (p_i − p_f)``); one animation holds
the clip's motion as LINEAR rotation and translation channels per joint, where the posed local transform is
exactly what the elastic FK of docs/conventions.md defines::

    rotation[t, i]    = m_f⁻¹ · m_i · r[t, i]
    translation[t, i] = m_f⁻¹ · (p_i − p_f) + (m_f⁻¹ · m_i) · o[t, i]

so any glTF viewer shows the same joint world transforms as :meth:`~mobjaverse.data.Clip.world`. A skin over
the joint nodes (inverse bind matrices: the inverse rest frames) is always written, so importers such as
Blender build an armature, not empties. With an asset, the mesh is a separate top-level node bound to that
skin, with normals, UVs and a material whose base colour is the asset's first PNG or JPEG texture (embedded
bytes, or the file its relative URI names beside the source, never outside that folder), or plain grey.
UVs are written with glTF's origin (the image's top left), converted from the stored convention
(:func:`mobjaverse.data.uv_origin`). Rotations are unit in float32, the precision written; skin weights are
normalised in float32, and a vertex the source left with no weight at all is bound to its nearest joint in
the rest pose (the mesh node's ``extras`` count them under ``weightless_vertices``). Every file passes the
Khronos glTF validator without errors or warnings (tests/writers). The asset must already be on the clip's
skeleton (:func:`mobjaverse.rig.asset_for_clip`).
"""

from __future__ import annotations

import base64
import json
import os
import struct
from pathlib import Path

import numpy as np

from .. import quat
from ..data import Asset, Clip, uvs_with_origin

_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class _Buffer:
    """Collects arrays into one binary buffer with a buffer view and an accessor each."""

    def __init__(self):
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, ctype: int, minmax: bool = False, target: int | None = None) -> int:
        dtype = {_FLOAT: "<f4", _USHORT: "<u2", _UINT: "<u4"}[ctype]
        a = np.ascontiguousarray(array, dtype=dtype)
        a2 = a.reshape(len(a), -1)
        self.blob += b"\0" * (-len(self.blob) % 4)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": a.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += a.tobytes()
        self.views.append(view)
        acc = {
            "bufferView": len(self.views) - 1,
            "componentType": ctype,
            "count": len(a2),
            "type": _TYPES[a2.shape[1]],
        }
        if minmax and len(a2):
            acc["min"] = [float(x) for x in a2.min(0)]
            acc["max"] = [float(x) for x in a2.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def unit_quaternions(q: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions as float32, normalised in float32 and clamped to [-1, 1].

    The file holds float32 (accessors) or its exact decimal (node JSON), so the unit length must hold in
    float32: a float64 quaternion a few ulps off unit, or its float32 rounding, can carry a component of
    ``1.0000001``, which the validator rejects as out of range.
    """
    q32 = np.asarray(q, dtype=np.float32)
    norm = np.sqrt(np.sum(q32 * q32, axis=-1, keepdims=True, dtype=np.float32))
    q32 = q32 / np.where(norm > 0, norm, np.float32(1))
    return np.clip(q32, np.float32(-1), np.float32(1))


def _rest_locals(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    """Rest local rotations ``m_f⁻¹ m_i (J, 4)`` and translations ``m_f⁻¹ (p_i − p_f) (J, 3)`` (float64)."""
    s = clip.skeleton
    m = s.rest_rotations.astype(np.float64)
    p = s.rest_positions.astype(np.float64)
    par = s.parents
    m_f = np.where((par >= 0)[:, None], m[np.maximum(par, 0)], quat.identity((), np.float64))
    p_f = np.where((par >= 0)[:, None], p[np.maximum(par, 0)], 0.0)
    return quat.mul(quat.conj(m_f), m), quat.rotate(quat.conj(m_f), p - p_f)


def _skin(skeleton, buf: _Buffer, doc: dict) -> None:
    """One skin over every joint node; inverse bind matrices are the inverse rest frames (column-major)."""
    g = quat.compose_matrix(skeleton.rest_positions.astype(np.float64), skeleton.rest_rotations.astype(np.float64))
    inv = np.linalg.inv(g)
    inv[:, 3] = (0.0, 0.0, 0.0, 1.0)  # exactly affine, as the validator requires
    ibm = inv.transpose(0, 2, 1).reshape(-1, 16)
    doc["skins"] = [
        {
            "name": "armature",
            "joints": list(range(skeleton.num_joints)),
            "skeleton": 0,
            "inverseBindMatrices": buf.add(ibm, _FLOAT),
        }
    ]


def _normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals; +Y where a vertex touches no face of non-zero area."""
    v = vertices.astype(np.float64)
    n = np.zeros_like(v)
    if len(faces):
        f = faces.astype(np.int64)
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        for k in range(3):
            np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-12
    n[ok] /= length[ok, None]
    n[~ok] = (0.0, 1.0, 0.0)
    return n


_IMAGE_MIMES = {b"\x89PNG": "image/png", b"\xff\xd8\xff": "image/jpeg"}


#: Largest texture file read from beside the source when the asset table holds only its URI.
MAX_TEXTURE_BYTES = 64 << 20


def _texture_bytes(asset: Asset, t) -> bytes | None:
    """A texture's bytes: embedded, or the file its relative URI names beside the source (never outside it)."""
    if t.data:
        return bytes(t.data)
    if not t.uri or ":" in t.uri.split("/")[0] or "://" in asset.provenance.source_path:
        return None  # data: and other schemes, or a remote source: nothing to read
    from urllib.parse import unquote

    folder = Path(asset.provenance.source_path).resolve().parent
    f = (folder / unquote(t.uri)).resolve()
    if not f.is_relative_to(folder) or not f.is_file() or f.stat().st_size > MAX_TEXTURE_BYTES:
        return None
    return f.read_bytes()


def _material(asset: Asset, buf: _Buffer, doc: dict) -> int:
    """The mesh's material: the first embedded PNG/JPEG texture as base colour when UVs exist, else plain grey."""
    mat: dict = {
        "name": f"{asset.asset_id}_material",
        "doubleSided": True,
        "pbrMetallicRoughness": {
            "baseColorFactor": [0.8, 0.8, 0.8, 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": 0.8,
        },
    }
    if asset.mesh.uvs is not None:
        for t in asset.mesh.textures:
            data = _texture_bytes(asset, t)
            mime = next((m for magic, m in _IMAGE_MIMES.items() if data and data.startswith(magic)), None)
            if mime is None:
                continue
            buf.blob += b"\0" * (-len(buf.blob) % 4)
            buf.views.append({"buffer": 0, "byteOffset": len(buf.blob), "byteLength": len(data)})
            buf.blob += data
            doc["images"] = [{"name": t.name or "texture", "mimeType": mime, "bufferView": len(buf.views) - 1}]
            doc["samplers"] = [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}]
            doc["textures"] = [{"sampler": 0, "source": 0}]
            mat["pbrMetallicRoughness"]["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
            mat["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0, "texCoord": 0}
            break
    doc["materials"] = [mat]
    return 0


#: How the writer binds a vertex whose skin weights are all zero (recorded in the mesh node's extras).
WEIGHTLESS_RULE = "nearest_joint"


def _skin_attributes(asset: Asset, num_joints: int) -> tuple[np.ndarray, np.ndarray, int]:
    """``JOINTS (N, K4) uint16`` and ``WEIGHTS (N, K4) float32`` (K4 a multiple of 4), and the weightless count.

    Weights are normalised in float32 so that each row sums to one as the validator checks it. A vertex with
    no weight at all (a source that left it unbound) is bound wholly to the joint nearest to it in the rest
    pose (:data:`WEIGHTLESS_RULE`), so that it moves with the body instead of staying at the rest pose.
    """
    n = len(asset.mesh.vertices)
    k = asset.skin.joints.shape[1]
    k4 = max(4, -(-k // 4) * 4)
    jj = np.zeros((n, k4), np.uint16)
    ww = np.zeros((n, k4), np.float32)
    w = np.clip(np.nan_to_num(asset.skin.weights.astype(np.float32)), 0, None)
    jj[:, :k] = np.where(w > 0, asset.skin.joints, 0)
    ww[:, :k] = w
    total = ww.sum(axis=1, dtype=np.float32)
    weightless = ~(total > 0)
    if weightless.any():
        v = asset.mesh.vertices[weightless].astype(np.float64)
        p = asset.skeleton.rest_positions.astype(np.float64)
        nearest = np.concatenate(
            [
                np.argmin(((c[:, None, :] - p[None]) ** 2).sum(-1), axis=1)
                for c in np.array_split(v, -(-len(v) // 4096))
            ]
        )  # in blocks of (4096, J) distances
        jj[weightless] = 0
        ww[weightless] = 0
        jj[weightless, 0] = nearest
        ww[weightless, 0] = 1
        total[weightless] = 1
    ww /= total[:, None]
    # float32 division leaves a residual of a few ulps: give it to each row's largest weight
    top = np.argmax(ww, axis=1)
    rows = np.arange(n)
    ww[rows, top] += np.float32(1) - ww.sum(axis=1, dtype=np.float32)
    return jj, ww, int(weightless.sum())


def _skin_mesh(asset: Asset, buf: _Buffer, doc: dict, num_joints: int) -> None:
    mesh = asset.mesh
    attrs = {
        "POSITION": buf.add(mesh.vertices, _FLOAT, minmax=True, target=34962),
        "NORMAL": buf.add(_normals(mesh.vertices, mesh.faces), _FLOAT, target=34962),
    }
    if mesh.uvs is not None:
        # glTF puts the UV origin at the image's top left; stored UVs keep their source's origin
        attrs["TEXCOORD_0"] = buf.add(uvs_with_origin(asset, "top_left"), _FLOAT, target=34962)
    node: dict = {"name": asset.asset_id, "mesh": 0, "skin": 0}
    if asset.skin is not None:
        jj, ww, weightless = _skin_attributes(asset, num_joints)
        for n in range(jj.shape[1] // 4):
            attrs[f"JOINTS_{n}"] = buf.add(jj[:, 4 * n : 4 * n + 4], _USHORT, target=34962)
            attrs[f"WEIGHTS_{n}"] = buf.add(ww[:, 4 * n : 4 * n + 4], _FLOAT, target=34962)
        if weightless:
            node["extras"] = {"weightless_vertices": weightless, "weightless_vertices_bound_to": WEIGHTLESS_RULE}
    prim = {"attributes": attrs, "mode": 4, "material": _material(asset, buf, doc)}
    if len(mesh.faces):
        prim["indices"] = buf.add(mesh.faces.reshape(-1), _UINT, target=34963)
    else:
        prim["mode"] = 0  # points: a mesh without faces still shows where its vertices are
    doc["meshes"] = [{"name": asset.asset_id, "primitives": [prim]}]
    doc["nodes"].append(node)
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)


def write_gltf(clip: Clip, path: str | os.PathLike, asset: Asset | None = None) -> Path:
    """Write ``clip`` to ``path`` (``.gltf`` with a data-URI buffer, or ``.glb``), with ``asset``'s mesh and skin.

    Args:
        clip: the motion; its skeleton gives the joint nodes.
        path: output file; the suffix picks the container.
        asset: optional rig with mesh, skin and textures, on the clip's skeleton (same joint count);
            :func:`mobjaverse.rig.asset_for_clip` maps an ingested asset onto a curated clip.

    Returns:
        The written path.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gltf", ".glb"):
        raise ValueError(f"{path}: write_gltf writes .gltf or .glb, not {suffix or 'no suffix'}")
    s, m = clip.skeleton, clip.motion
    j = s.num_joints
    if asset is not None and asset.skeleton.num_joints != j:
        raise ValueError(f"asset {asset.asset_id} has {asset.skeleton.num_joints} joints, clip {clip.clip_id} has {j}")
    rel_rot, rel_pos = _rest_locals(clip)
    names = s.joint_names or tuple(f"joint{i}" for i in range(j))
    nodes = [
        {
            "name": names[i],
            "rotation": [float(x) for x in unit_quaternions(quat.to_xyzw(rel_rot[i]))],
            "translation": [float(x) for x in rel_pos[i]],
        }
        for i in range(j)
    ]
    for i in range(1, j):
        nodes[s.parents[i]].setdefault("children", []).append(i)
    doc = {
        "asset": {"version": "2.0", "generator": "mobjaverse.writers.gltf"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
    }
    buf = _Buffer()
    times = buf.add(np.arange(m.num_frames) / m.fps, _FLOAT, minmax=True)
    r = m.rotations.astype(np.float64)
    o = m.offsets.astype(np.float64)
    channels, samplers = [], []
    for i in range(j):
        rot = unit_quaternions(quat.to_xyzw(quat.canonical(quat.mul(rel_rot[i], r[:, i]))))  # (T, 4)
        tr = rel_pos[i] + quat.rotate(rel_rot[i], o[:, i])  # (T, 3)
        for prop, values in (("rotation", rot), ("translation", tr)):
            samplers.append({"input": times, "output": buf.add(values, _FLOAT), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": i, "path": prop}})
    doc["animations"] = [{"name": clip.clip_name, "channels": channels, "samplers": samplers}]
    _skin(s, buf, doc)
    if asset is not None and asset.mesh is not None:
        _skin_mesh(asset, buf, doc, j)
    doc["accessors"], doc["bufferViews"] = buf.accessors, buf.views
    blob = bytes(buf.blob) + b"\0" * (-len(buf.blob) % 4)
    doc["buffers"] = [{"byteLength": len(blob)}]
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gltf":
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
        out = json.dumps(doc, indent=1).encode("utf-8")
    else:
        text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
        text += b" " * (-len(text) % 4)
        out = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + 8 + len(blob))
        out += struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(out)
    os.replace(tmp, path)  # a reader never sees half a file
    return path

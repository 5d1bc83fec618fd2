"""Small glTF / GLB files built in the test's tmp_path: a builder plus the fixtures the reader tests use.

The builder writes the JSON by hand (not through the reader's code), so a fixture can also be broken on
purpose: an accessor count past its buffer, a cycle in the node graph, a NaN keyframe, an escaping URI.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

FLOAT, BYTE, UBYTE, SHORT, USHORT, UINT = 5126, 5120, 5121, 5122, 5123, 5125
_DTYPES = {FLOAT: "<f4", BYTE: "<i1", UBYTE: "<u1", SHORT: "<i2", USHORT: "<u2", UINT: "<u4"}
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class GltfBuilder:
    """Accumulates a glTF document and one binary buffer."""

    def __init__(self):
        self.doc: dict = {"asset": {"version": "2.0"}, "nodes": [], "accessors": [], "bufferViews": []}
        self.blob = bytearray()

    def accessor(self, values, ctype: int = FLOAT, normalized: bool = False, **extra) -> int:
        a = np.asarray(values)
        a2 = a.reshape(len(a), -1)
        if normalized and ctype != FLOAT:  # quantise floats in [-1, 1] / [0, 1] to the integer type
            info = np.iinfo(np.dtype(_DTYPES[ctype]))
            a2 = np.round(a2 * info.max)
        raw = np.ascontiguousarray(a2, dtype=_DTYPES[ctype]).tobytes()
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(raw)})
        self.blob += raw
        acc = {
            "bufferView": len(self.doc["bufferViews"]) - 1,
            "componentType": ctype,
            "count": len(a2),
            "type": _TYPES[a2.shape[1]],
        }
        if normalized:
            acc["normalized"] = True
        acc.update(extra)
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def node(self, **fields) -> int:
        self.doc["nodes"].append({k: v for k, v in fields.items() if v is not None})
        return len(self.doc["nodes"]) - 1

    def child(self, parent: int, child: int) -> None:
        self.doc["nodes"][parent].setdefault("children", []).append(child)

    def animation(self, channels, name: str | None = None) -> int:
        """``channels``: ``(node, path, times, values, interpolation)`` tuples; values in glTF order (x, y, z, w)."""
        anim: dict = {"channels": [], "samplers": []}
        if name is not None:
            anim["name"] = name
        for node, path, times, values, interp in channels:
            t = self.accessor(np.asarray(times, np.float64).reshape(-1, 1))
            v = values if isinstance(values, int) else self.accessor(np.asarray(values, np.float64))
            anim["samplers"].append({"input": t, "output": v, "interpolation": interp})
            anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}})
        self.doc.setdefault("animations", []).append(anim)
        return len(self.doc["animations"]) - 1

    def skinned_mesh(
        self,
        joints: list[int],
        positions,
        weights,
        joint_idx,
        ibm=None,
        indices=None,
        uvs=None,
        mode: int | None = None,
        parent: int | None = None,
    ) -> int:
        """A mesh node with a skin over ``joints``; ``weights``/``joint_idx`` are ``(N, 4k)`` (k sets)."""
        skin: dict = {"joints": list(joints)}
        if ibm is not None:
            skin["inverseBindMatrices"] = self.accessor(np.asarray(ibm).transpose(0, 2, 1).reshape(-1, 16))
        self.doc.setdefault("skins", []).append(skin)
        pos = np.asarray(positions, np.float64)
        attrs = {"POSITION": self.accessor(pos, min=pos.min(0).tolist(), max=pos.max(0).tolist())}
        w, j = np.asarray(weights), np.asarray(joint_idx)
        for k in range(w.shape[1] // 4):
            attrs[f"JOINTS_{k}"] = self.accessor(j[:, 4 * k : 4 * k + 4], UBYTE)
            attrs[f"WEIGHTS_{k}"] = self.accessor(
                w[:, 4 * k : 4 * k + 4], UBYTE if k % 2 else FLOAT, normalized=k % 2 == 1
            )
        if uvs is not None:
            attrs["TEXCOORD_0"] = self.accessor(np.asarray(uvs, np.float64))
        prim: dict = {"attributes": attrs}
        if indices is not None:
            prim["indices"] = self.accessor(np.asarray(indices).reshape(-1, 1), USHORT)
        if mode is not None:
            prim["mode"] = mode
        self.doc.setdefault("meshes", []).append({"primitives": [prim]})
        n = self.node(name="body", mesh=len(self.doc["meshes"]) - 1, skin=len(self.doc["skins"]) - 1)
        if parent is not None:
            self.child(parent, n)
        return n

    def scene(self, tops: list[int]) -> None:
        self.doc["scenes"] = [{"nodes": list(tops)}]
        self.doc["scene"] = 0

    def _buffer(self) -> bytes:
        return bytes(self.blob) + b"\0" * (-len(self.blob) % 4)

    def save_gltf(self, path: Path, bin_name: str | None = None) -> Path:
        """``.gltf`` with the buffer as a data URI, or as an external file ``bin_name`` beside it."""
        blob = self._buffer()
        doc = json.loads(json.dumps(self.doc))
        buf = {"byteLength": len(blob)}
        if bin_name is None:
            buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        else:
            (path.parent / bin_name).write_bytes(blob)
            buf["uri"] = bin_name
        doc["buffers"] = [buf]
        path.write_text(json.dumps(doc))
        return path

    def save_glb(self, path: Path) -> Path:
        blob = self._buffer()
        doc = dict(self.doc, buffers=[{"byteLength": len(blob)}])
        text = json.dumps(doc).encode()
        text += b" " * (-len(text) % 4)
        body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        return path


def quat_xyzw(axis, angle: float) -> list[float]:
    """glTF-order quaternion of a rotation by ``angle`` radians about ``axis``."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return [*(a * np.sin(angle / 2)), np.cos(angle / 2)]


def two_bone(interp: str = "LINEAR", path: str = "rotation", times=(0.0, 1.0), values=None) -> GltfBuilder:
    """Root at the origin with a child at (1, 0, 0); one channel animates the root."""
    b = GltfBuilder()
    root = b.node(name="root")
    tip = b.node(name="tip", translation=[1.0, 0, 0])
    b.child(root, tip)
    b.scene([root])
    if values is None:
        values = [quat_xyzw([0, 1, 0], 0.0), quat_xyzw([0, 1, 0], np.pi / 2)]
    b.animation([(root, path, list(times), values, interp)], name="move")
    return b


def skinned_chain(
    num_joints: int = 3, armature_rotation=None, armature_scale=None, bend: float = 0.4, frames: int = 5
) -> GltfBuilder:
    """An animated chain of ``num_joints`` under a non-joint 'Armature' node, with a skinned strip mesh.

    Bones are 0.5 m along +Y; the armature node may be rotated and scaled; every joint bends about Z over
    ``frames`` keys, and the root also translates. Vertices sit on the bones, two influence sets each.
    """
    b = GltfBuilder()
    arm = b.node(name="Armature", rotation=armature_rotation, scale=armature_scale)
    joints = []
    for i in range(num_joints):
        joints.append(b.node(name=f"bone{i}", translation=[0.0, 0.5 if i else 0.0, 0.0]))
        b.child(joints[i - 1] if i else arm, joints[-1])
    # world matrices of the default pose give the inverse bind matrices
    world = [np.eye(4)]
    for i in range(num_joints):
        m = np.eye(4)
        m[1, 3] = 0.5 if i else 0.0
        world.append(world[-1] @ m)
    arm_m = np.eye(4)
    if armature_rotation is not None or armature_scale is not None:
        from mobjaverse import quat

        q = quat.from_xyzw(np.asarray(armature_rotation or [0, 0, 0, 1.0]))
        arm_m = quat.compose_matrix(np.zeros(3), q, np.asarray(armature_scale or [1, 1, 1.0]))
    ibm = np.stack([np.linalg.inv(arm_m @ w) for w in world[1:]])
    ys = np.linspace(0, 0.5 * (num_joints - 1), 4 * num_joints)
    pos = np.stack([np.where(np.arange(len(ys)) % 2, 0.05, -0.05), ys, np.zeros_like(ys)], -1)
    uvs = pos[:, :2].copy()
    pos = pos @ arm_m[:3, :3].T  # the bind pose is the armature's default pose, in scene space
    bone = np.clip(np.floor(ys / 0.5).astype(int), 0, num_joints - 1)
    nxt = np.minimum(bone + 1, num_joints - 1)
    frac = ys / 0.5 - bone
    jidx = np.zeros((len(ys), 8), int)
    wts = np.zeros((len(ys), 8))
    jidx[:, 0], jidx[:, 4] = bone, nxt
    wts[:, 0], wts[:, 4] = 1 - 0.5 * frac, 0.5 * frac
    tri = [[k, k + 1, k + 2] for k in range(len(ys) - 2)]
    mesh_node = b.skinned_mesh(joints, pos, wts, jidx, ibm=ibm, indices=np.asarray(tri), uvs=uvs)
    b.scene([arm, mesh_node])
    t = np.linspace(0, 1, frames)
    chans = [
        (j, "rotation", t, [quat_xyzw([0, 0, 1], bend * np.sin(3 * s + i)) for s in t], "LINEAR")
        for i, j in enumerate(joints)
    ]
    chans.append((joints[0], "translation", t, [[0.2 * s, 0.1 * s * s, 0.0] for s in t], "LINEAR"))
    b.animation(chans, name="bend")
    return b

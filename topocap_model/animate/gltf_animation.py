"""Write a motion into a copy of a rig's glTF as a new animation (mesh, skin, materials and animations kept).

The motion is a clip on the skeleton the glTF reader makes of the file (``asset.meta["joint_nodes"]`` maps
joints to nodes). Each joint node's world transform at frame t is set to the clip's posed global
``(m*, p*)`` (model space is the glTF's scene space) with the node's rest world scale kept; its local
TRS is then ``W_parent(t)⁻¹ · W(t)``, where a parent that is no joint keeps its default transform (moved
along with any joint above it). One rotation, translation and (when not 1) scale channel per joint node,
sampled LINEAR at the clip's frame rate, in one new animation. Read back by the glTF reader, that
animation gives the clip's motion again.

Output is a ``.glb``; buffers and images of a ``.gltf`` source are embedded (URIs must stay inside the
source's folder).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mobjaverse import kinematics, quat
from mobjaverse.data import Asset, Clip
from mobjaverse.writers.gltf import unit_quaternions

_FLOAT = 5126


def _safe_uri(uri: str | None, where: Path) -> None:
    if not uri or uri.startswith("data:"):
        return
    p = Path(uri)
    if p.is_absolute() or ".." in p.parts or "://" in uri:
        raise ValueError(f"{where}: refusing external URI {uri!r} (outside the file's folder)")


def node_locals(clip: Clip, asset: Asset, parents: np.ndarray, default_local: np.ndarray) -> dict[int, np.ndarray]:
    """``node -> (T, 4, 4)`` local matrices of the joint nodes that pose the glTF like ``clip``."""
    nodes = asset.meta.get("joint_nodes")
    if not nodes or len(nodes) != clip.skeleton.num_joints:
        raise ValueError(f"asset {asset.asset_id}: no joint-to-node map for its {clip.skeleton.num_joints} joints")
    s, m = clip.skeleton, clip.motion
    g_rot, g_pos = kinematics.forward(s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets)
    t = m.num_frames
    # Default (rest) world of every node, parents first.
    order = sorted(range(len(parents)), key=lambda n: _depth(parents, n))
    rest_world: dict[int, np.ndarray] = {}
    for n in order:
        p = int(parents[n])
        rest_world[n] = default_local[n] if p < 0 else rest_world[p] @ default_local[n]
    joint_of = {int(n): j for j, n in enumerate(nodes) if n is not None and int(n) >= 0}
    world: dict[int, np.ndarray] = {}
    for n in order:
        p = int(parents[n])
        if n in joint_of:
            j = joint_of[n]
            scale = np.linalg.norm(rest_world[n][:3, :3], axis=0)  # rest world scale, kept
            w = np.zeros((t, 4, 4))
            w[:, :3, :3] = quat.to_matrix(g_rot[:, j].astype(np.float64)) * scale
            w[:, :3, 3] = g_pos[:, j]
            w[:, 3, 3] = 1.0
            world[n] = w
        elif p >= 0 and p in world:
            world[n] = world[p] @ default_local[n]
    out = {}
    for n in joint_of:
        p = int(parents[n])
        pw = world.get(p, rest_world[p] if p >= 0 else np.eye(4)) if p >= 0 else np.eye(4)
        out[n] = np.linalg.inv(pw) @ world[n]
    return out


def _depth(parents: np.ndarray, n: int) -> int:
    d = 0
    while parents[n] >= 0:
        n = int(parents[n])
        d += 1
    return d


def _trs(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(T, 4, 4)`` -> translations ``(T, 3)``, quaternions ``(T, 4)`` w-first (sign-continuous), scales."""
    t, q, s = quat.decompose_matrix(mats)
    for k in range(1, len(q)):  # no sign flips between frames, so LINEAR interpolation takes the short way
        if np.dot(q[k], q[k - 1]) < 0:
            q[k] = -q[k]
    return t, q, s


def write_animation(
    source: str | os.PathLike, clip: Clip, asset: Asset, out: str | os.PathLike, name: str = "topocap"
) -> Path:
    """Copy the glTF ``source`` to ``out`` (``.glb``) with ``clip``'s motion as a new animation ``name``."""
    import pygltflib

    from mobjaverse.readers.base import DEFAULT_LIMITS
    from mobjaverse.readers.gltf_io import load_document
    from mobjaverse.readers.gltf_scene import build_hierarchy

    source, out = Path(source), Path(out)
    if out.suffix.lower() != ".glb":
        raise ValueError(f"{out}: the animated copy is written as .glb")
    h = build_hierarchy(load_document(source, DEFAULT_LIMITS))
    locals_ = node_locals(clip, asset, np.asarray(h.parents), np.asarray(h.local))
    g = pygltflib.GLTF2().load(str(source))
    for b in g.buffers or []:
        _safe_uri(b.uri, source)
    for im in g.images or []:
        _safe_uri(im.uri, source)
    g.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
    if any(im.uri and not im.uri.startswith("data:") for im in g.images or []):
        # image files beside a .gltf: embedded as data URIs (images already in the binary chunk stay there)
        g.convert_images(pygltflib.ImageFormat.DATAURI, path=str(source.parent))
    blob = bytearray(g.binary_blob() or b"")

    def add(array: np.ndarray, typ: str, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array, dtype="<f4")
        blob.extend(b"\0" * (-len(blob) % 4))
        g.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=a.nbytes))
        blob.extend(a.tobytes())
        flat = a.reshape(len(a), -1)
        acc = pygltflib.Accessor(bufferView=len(g.bufferViews) - 1, componentType=_FLOAT, count=len(a), type=typ)
        if minmax:
            acc.min, acc.max = [float(x) for x in flat.min(0)], [float(x) for x in flat.max(0)]
        g.accessors.append(acc)
        return len(g.accessors) - 1

    m = clip.motion
    times = add(np.arange(m.num_frames) / m.fps, "SCALAR", minmax=True)
    anim = pygltflib.Animation(name=name, samplers=[], channels=[])
    for node, mats in sorted(locals_.items()):
        t, q, s = _trs(mats)
        # unit in float32, as the file stores them (the validator refuses a component of 1.0000001)
        paths = [("translation", t, "VEC3"), ("rotation", quat.to_xyzw(unit_quaternions(q)), "VEC4")]
        if not np.allclose(s, 1.0, atol=1e-6):
            paths.append(("scale", s, "VEC3"))
        for path, values, typ in paths:
            sampler = pygltflib.AnimationSampler(input=times, output=add(values, typ), interpolation="LINEAR")
            anim.samplers.append(sampler)
            target = pygltflib.AnimationChannelTarget(node=node, path=path)
            anim.channels.append(pygltflib.AnimationChannel(sampler=len(anim.samplers) - 1, target=target))
    g.animations = [*(g.animations or []), anim]
    if not g.buffers:
        g.buffers = [pygltflib.Buffer()]
    g.buffers[0].byteLength = len(blob)
    g.buffers[0].uri = None
    g.set_binary_blob(bytes(blob))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    g.save_binary(str(tmp))
    os.replace(tmp, out)
    return out

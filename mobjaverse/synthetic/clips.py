"""Random rigs and motion: trees, skeletons, smooth motion and tube meshes, and the clips and assets built of them.

Everything is deterministic for a seed. Skeletons are random trees (chains, limbs, fans) or stylised creatures
with bones of plausible length and random directions; motion is a sum of smooth sinusoids per joint, optionally
with root translation and elastic offsets; assets get a tube mesh around each bone with distance-based skin
weights.
"""

from __future__ import annotations

import numpy as np

from .. import kinematics, quat
from ..data import Asset, Clip, Mesh, Motion, Provenance, Skeleton, Skin


def random_parents(num_joints: int, rng: np.random.Generator, chain_bias: float = 0.7) -> np.ndarray:
    """A random topologically sorted parent array; ``chain_bias`` is the chance a joint extends the last one."""
    parents = np.full(num_joints, -1, dtype=np.int32)
    for j in range(1, num_joints):
        parents[j] = j - 1 if rng.random() < chain_bias else rng.integers(0, j)
    return parents


def creature_parents(legs: int, spine: int = 4, leg_len: int = 3, tail: int = 0, head: int = 2) -> np.ndarray:
    """A stylised creature: a spine with ``legs`` limbs spread along it, a head chain and a tail chain."""
    parents = [-1]
    spine_ids = [0]
    for _ in range(spine - 1):
        parents.append(spine_ids[-1])
        spine_ids.append(len(parents) - 1)
    for k in range(legs):
        attach = spine_ids[min(len(spine_ids) - 1, (k // 2) * max(1, (spine - 1) // max(1, legs // 2 - 0)))]
        prev = attach
        for _ in range(leg_len):
            parents.append(prev)
            prev = len(parents) - 1
    prev = spine_ids[-1]
    for _ in range(head):
        parents.append(prev)
        prev = len(parents) - 1
    prev = 0
    for _ in range(tail):
        parents.append(prev)
        prev = len(parents) - 1
    return np.asarray(parents, dtype=np.int32)


def random_skeleton(
    num_joints: int | None = None,
    rng: np.random.Generator | None = None,
    parents: np.ndarray | None = None,
    bone_length: float = 0.1,
    random_rest_rotations: bool = True,
) -> Skeleton:
    """A skeleton with random bone directions, about ``bone_length`` metres per bone, root above the ground."""
    rng = rng or np.random.default_rng(0)
    if parents is None:
        parents = random_parents(num_joints or 16, rng)
    parents = np.asarray(parents, dtype=np.int32)
    j = len(parents)
    pos = np.zeros((j, 3))
    pos[0] = [0.0, 1.0, 0.0]
    for i in range(1, j):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d) + 1e-9
        pos[i] = pos[parents[i]] + d * bone_length * rng.uniform(0.6, 1.4)
    rot = quat.normalize(rng.normal(size=(j, 4))) if random_rest_rotations else quat.identity((j,))
    return Skeleton(parents, rot, pos)


def random_motion(
    skeleton: Skeleton,
    num_frames: int,
    rng: np.random.Generator | None = None,
    fps: float = 30.0,
    amplitude: float = 0.6,
    root_motion: bool = True,
    elastic: float = 0.0,
) -> Motion:
    """Smooth motion: per joint, axis-angle rotations from a few sinusoids; root drift; optional stretch."""
    rng = rng or np.random.default_rng(0)
    j = skeleton.num_joints
    t = np.arange(num_frames)[:, None] / fps  # (T, 1)
    freq = rng.uniform(0.3, 2.0, size=(3, j, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(3, j, 3))
    amp = rng.uniform(0, amplitude, size=(3, j, 3)) / 3
    aa = sum(amp[k] * np.sin(2 * np.pi * freq[k] * t[..., None] + phase[k]) for k in range(3))  # (T, J, 3)
    angle = np.linalg.norm(aa, axis=-1)
    rot = quat.from_axis_angle(np.where(angle[..., None] > 1e-9, aa, [1.0, 0, 0]), angle)
    off = np.zeros((num_frames, j, 3))
    if root_motion:
        v = rng.normal(size=3) * np.array([0.5, 0.05, 0.5])
        off[:, 0] = v * t + 0.02 * np.sin(2 * np.pi * 1.5 * t + rng.uniform(0, 6))
        # offsets live in the joint's rest frame: turn the world drift into it
        off[:, 0] = quat.rotate(quat.conj(skeleton.rest_rotations[0]), off[:, 0])
    if elastic > 0:
        off[:, 1:] += elastic * np.sin(2 * np.pi * rng.uniform(0.5, 2, (j - 1, 3)) * t[..., None])
    return Motion(fps, rot, off)


def tube_mesh(skeleton: Skeleton, radius: float = 0.02, sides: int = 6, rings: int = 3) -> tuple[Mesh, Skin]:
    """A tube around each bone, skinned to its two end joints by distance along the bone."""
    verts, faces, joints, weights = [], [], [], []
    p = skeleton.rest_positions.astype(np.float64)
    for i in range(1, skeleton.num_joints):
        f = skeleton.parents[i]
        a, b = p[f], p[i]
        axis = b - a
        length = np.linalg.norm(axis)
        if length < 1e-8:
            continue
        axis /= length
        ref = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(axis, ref)
        u /= np.linalg.norm(u)
        w = np.cross(axis, u)
        base = len(verts)
        for r in range(rings):
            s = r / (rings - 1)
            c = a + axis * length * s
            for k in range(sides):
                ang = 2 * np.pi * k / sides
                verts.append(c + radius * (np.cos(ang) * u + np.sin(ang) * w))
                joints.append([f, i])
                weights.append([1 - s, s])
        for r in range(rings - 1):
            for k in range(sides):
                v0 = base + r * sides + k
                v1 = base + r * sides + (k + 1) % sides
                v2 = v0 + sides
                v3 = v1 + sides
                faces += [[v0, v1, v2], [v1, v3, v2]]
    verts = np.asarray(verts, dtype=np.float32).reshape(-1, 3)
    uvs = np.stack([verts[:, 0], verts[:, 1]], axis=-1) if len(verts) else None
    mesh = Mesh(verts, np.asarray(faces, dtype=np.int32).reshape(-1, 3), uvs)
    skin = Skin(
        np.asarray(joints, np.int32).reshape(-1, 2),
        np.asarray(weights, np.float32).reshape(-1, 2),
        skeleton.num_joints,
    )
    return mesh, skin


def make_clip(
    index: int,
    num_joints: int = 16,
    num_frames: int = 64,
    seed: int = 0,
    fps: float = 30.0,
    parents: np.ndarray | None = None,
    skinned: bool = True,
    category: str | None = None,
    source_format: str = "synthetic",
) -> Clip:
    """One generated clip, reproducible from ``(index, seed)``."""
    rng = np.random.default_rng([seed, index])
    skel = random_skeleton(num_joints, rng, parents=parents)
    motion = random_motion(skel, num_frames, rng, fps=fps)
    w = tube_mesh(skel)[1].joint_weight if skinned else np.zeros(skel.num_joints, np.float32)
    aid = f"synthetic{seed:04d}{index:08d}"
    prov = Provenance(f"synthetic://{seed}/{index}", f"{seed:032x}{index:032x}", source_format, "CC0-1.0", fps)
    meta = {} if category is None else {"category": category, "category_inferred": False}
    return Clip(f"{aid}/0000", aid, f"synthetic_{index}", skel, motion, prov, w, meta)


def make_asset(clip: Clip) -> Asset:
    """The asset (tube mesh, skin) that goes with a generated clip."""
    mesh, skin = tube_mesh(clip.skeleton)
    return Asset(clip.asset_id, clip.skeleton, clip.provenance, mesh, skin)


def world_positions(clip: Clip) -> np.ndarray:
    """``(T, J, 3)`` joint world positions of a clip by the reference FK."""
    s, m = clip.skeleton, clip.motion
    return kinematics.forward(s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets)[1]

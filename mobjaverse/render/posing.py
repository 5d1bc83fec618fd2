"""What a renderer draws for one clip: the posed surface per frame, its texture, and the posed joints.

* An asset with a mesh and a skin is posed by linear-blend skinning (the skinning matrices of
  :func:`mobjaverse.kinematics.skinning_matrices`, blended per vertex in float32) at every rendered frame.
* A rig without a skinned mesh (mocap, bare skeletons, rigid hierarchies) is drawn as bone capsules: a
  cylinder along each bone, bound rigidly to the bone's parent joint, a ball at every joint, and a short
  nose on every leaf (along its rest +Y) so that a leaf's, or a single joint's, turning shows.
* A curated clip may have lost joints (pruned, collapsed) and been standardised: :func:`match_asset` moves
  the asset's skin onto the clip's joints (weights of removed joints go to the nearest kept ancestor, the
  rule ``clip.meta["source_joints"]`` records) and applies the clip's standardisation to the mesh.

UVs: stored UVs keep each source's own convention (:func:`mobjaverse.data.uv_origin`, docs/conventions.md);
:class:`Geometry` holds them with the origin at the bottom left (OpenGL's).
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import kinematics, quat
from ..data import Asset, Clip, Mesh, Skin, uvs_with_origin

log = logging.getLogger(__name__)

#: Textures larger than this (bytes on disk or embedded, or pixels) are not loaded; the mesh is shaded instead.
MAX_TEXTURE_BYTES = 64 << 20
MAX_TEXTURE_PIXELS = 8192 * 8192


@dataclass
class Geometry:
    """The posed drawing of one clip at ``frames``.

    Attributes:
        vertices: ``(M, N, 3)`` float32 posed vertices, one set per rendered frame.
        faces: ``(F, 3)`` int32.
        joints: ``(M, J, 3)`` posed joint positions; ``parents (J,)`` their tree (for the skeleton overlay).
        frames: ``(M,)`` the clip's frame index of each rendered frame.
        kind: ``skinned_mesh`` or ``bone_capsules``.
        uvs: ``(N, 2)`` with the origin at the bottom left, or None; ``texture`` ``(H, W, 3|4)`` uint8 or None.
        bounds_points: points of the whole clip (every frame) the cameras are fitted to.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    parents: np.ndarray
    frames: np.ndarray
    kind: str
    bounds_points: np.ndarray
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None

    @property
    def textured(self) -> bool:
        return self.texture is not None and self.uvs is not None


def frame_indices(num_frames: int, count: int) -> np.ndarray:
    """``count`` frames spread evenly over ``[0, num_frames)``, first and last included (all when count <= 0)."""
    if count <= 0 or count >= num_frames:
        return np.arange(num_frames)
    return np.unique(np.round(np.linspace(0, num_frames - 1, count)).astype(np.int64))


def _nearest_kept(parents: np.ndarray, kept: np.ndarray) -> np.ndarray:
    new_of = -np.ones(len(parents), dtype=np.int64)
    new_of[kept] = np.arange(len(kept))
    target = np.zeros(len(parents), dtype=np.int64)
    for j in range(len(parents)):
        target[j] = new_of[j] if new_of[j] >= 0 else (target[parents[j]] if parents[j] >= 0 else 0)
    return target


def match_asset(asset: Asset, clip: Clip) -> Asset:
    """The asset as ``clip`` sees it: skin over the clip's joints, mesh moved by the clip's standardisation."""
    src = clip.meta.get("source_joints")
    mesh, skin = asset.mesh, asset.skin
    if src is None and asset.skeleton.num_joints != clip.skeleton.num_joints:
        raise ValueError(
            f"{clip.clip_id}: asset {asset.asset_id} has {asset.skeleton.num_joints} joints, the clip "
            f"{clip.skeleton.num_joints}, and the clip records no source_joints"
        )
    if skin is not None and src is not None:
        src = np.asarray(src, dtype=np.int64)
        if src.shape != (clip.skeleton.num_joints,) or src.max() >= asset.skeleton.num_joints:
            raise ValueError(f"{clip.clip_id}: source_joints does not fit asset {asset.asset_id}")
        jj = _nearest_kept(asset.skeleton.parents, src)[skin.joints]
        skin = Skin(jj.astype(np.int32), skin.weights, clip.skeleton.num_joints)  # duplicates simply add up in LBS
    std = clip.meta.get("standardise")
    if mesh is not None and std is not None:
        r = np.asarray(std["rotation"], np.float64)
        v = std["scale"] * quat.rotate(
            np.broadcast_to(r, mesh.vertices.shape[:-1] + (4,)), mesh.vertices.astype(np.float64)
        ) + np.asarray(std["translation"], np.float64)
        mesh = Mesh(v, mesh.faces, mesh.uvs, mesh.textures)
    return Asset(asset.asset_id, clip.skeleton, asset.provenance, mesh, skin, dict(asset.meta))


# -- textures ------------------------------------------------------------------------------------------
def load_texture(asset: Asset) -> np.ndarray | None:
    """The asset's first readable texture as ``(H, W, 3|4)`` uint8, or None (no texture, unreadable, too big).

    A ``uri`` is resolved inside the source file's folder (never outside it); embedded bytes are decoded.
    """
    from PIL import Image

    if asset.mesh is None:
        return None
    for tex in asset.mesh.textures:
        try:
            data = tex.data
            if data is None and tex.uri:
                from ..readers.base import safe_join

                src = Path(asset.provenance.source_path)
                path = safe_join(src.parent, tex.uri, src)
                if not path.is_file() or path.stat().st_size > MAX_TEXTURE_BYTES:
                    continue
                data = path.read_bytes()
            if not data or len(data) > MAX_TEXTURE_BYTES:
                continue
            with Image.open(io.BytesIO(data)) as im:
                if im.width * im.height > MAX_TEXTURE_PIXELS:
                    continue
                im = im.convert("RGBA" if "A" in im.getbands() else "RGB")
                return np.asarray(im, dtype=np.uint8).copy()
        except Exception as e:  # an unreadable texture only means a shaded render
            log.info("%s: texture %s unreadable (%s); shading instead", asset.asset_id, tex.name or tex.uri, e)
    return None


def gl_uvs(asset: Asset) -> np.ndarray | None:
    """The mesh's UVs with the origin at the bottom left (see the module docstring), or None."""
    return uvs_with_origin(asset, "bottom_left")


# -- bone capsules -------------------------------------------------------------------------------------
def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _ball(centre: np.ndarray, radius: float, lat: int = 5, lon: int = 8) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0, np.pi, lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, lon, endpoint=False)
    ring = np.stack(
        [np.sin(th)[:, None] * np.cos(ph), np.cos(th)[:, None].repeat(lon, 1), np.sin(th)[:, None] * np.sin(ph)], -1
    ).reshape(-1, 3)
    v = np.concatenate([[[0, 1.0, 0]], ring, [[0, -1.0, 0]]]) * radius + centre
    faces = [[0, 1 + (k + 1) % lon, 1 + k] for k in range(lon)]
    for r in range(lat - 2):
        for k in range(lon):
            a, b = 1 + r * lon + k, 1 + r * lon + (k + 1) % lon
            faces += [[a, b, a + lon], [b, b + lon, a + lon]]
    last, base = len(v) - 1, 1 + (lat - 2) * lon
    faces += [[last, base + k, base + (k + 1) % lon] for k in range(lon)]
    return v, np.asarray(faces)


def _tube(a: np.ndarray, b: np.ndarray, radius: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    axis = (b - a) / np.linalg.norm(b - a)
    u, w = _frame(axis)
    ang = 2 * np.pi * np.arange(sides) / sides
    circle = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    v = np.concatenate([a + circle, b + circle])
    k = np.arange(sides)
    k1 = (k + 1) % sides
    faces = np.concatenate([np.stack([k, k1, k + sides], 1), np.stack([k1, k1 + sides, k + sides], 1)])
    return v, faces


def capsule_radius(clip: Clip, joints_world: np.ndarray) -> float:
    """2.5% of the rest skeleton's extent, and at least 0.8% (4% for a single joint) of the clip's joint box."""
    from .cameras import bounds

    travel = bounds(joints_world)[1]
    if clip.skeleton.num_joints == 1:
        return 0.04 * travel if travel > 1e-3 else 0.05
    return max(0.025 * clip.skeleton.extent(), 0.008 * travel)


def capsule_rig(clip: Clip, radius: float | None = None, joints_world: np.ndarray | None = None) -> tuple[Mesh, Skin]:
    """Bone capsules in the rest pose, each part bound rigidly (weight 1) to one joint."""
    s = clip.skeleton
    p = s.rest_positions.astype(np.float64)
    if radius is None:
        radius = capsule_radius(clip, clip.world()[1] if joints_world is None else joints_world)
    r = radius
    verts, faces, owner, n = [], [], [], 0
    for j in range(s.num_joints):
        v, f = _ball(p[j], 1.4 * r)
        verts.append(v), faces.append(f + n), owner.append(np.full(len(v), j))
        n += len(v)
        par = s.parents[j]
        if par >= 0 and np.linalg.norm(p[j] - p[par]) > 1e-6 * s.extent():
            v, f = _tube(p[par], p[j], r)
            verts.append(v), faces.append(f + n), owner.append(np.full(len(v), par))
            n += len(v)
        if not any(s.parents[k] == j for k in range(j + 1, s.num_joints)):
            # a leaf gets a short nose along its rest orientation's +Y, so that its turning shows
            tip = p[j] + quat.rotate(s.rest_rotations[j].astype(np.float64), np.array([0.0, 3.0 * r, 0.0]))
            v, f = _tube(p[j], tip, 0.6 * r)
            verts.append(v), faces.append(f + n), owner.append(np.full(len(v), j))
            n += len(v)
    joints = np.concatenate(owner)[:, None]
    mesh = Mesh(np.concatenate(verts), np.concatenate(faces))
    return mesh, Skin(joints, np.ones_like(joints, dtype=np.float32), s.num_joints)


# -- posing --------------------------------------------------------------------------------------------
def _skin_frames(mesh: Mesh, skin: Skin, clip: Clip, frames: np.ndarray, world=None) -> np.ndarray:
    """LBS of ``mesh`` at ``frames``: :func:`mobjaverse.kinematics.linear_blend_skin` in float32, blending the
    ``(3, 4)`` skinning matrices per vertex (the skin's weights are normalised; unweighted vertices stay put)."""
    s = clip.skeleton
    g_rot, g_pos = world if world is not None else clip.world()
    mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, g_rot[frames], g_pos[frames])
    mats = mats[:, :, :3, :].astype(np.float32)
    v = mesh.vertices
    w, j = skin.weights, skin.joints
    unweighted = w.sum(axis=1) <= 0
    out = np.empty((len(frames), len(v), 3), np.float32)
    for i in range(len(frames)):
        b = w[:, 0, None, None] * mats[i, j[:, 0]]
        for k in range(1, j.shape[1]):
            b += w[:, k, None, None] * mats[i, j[:, k]]
        out[i] = np.einsum("nij,nj->ni", b[:, :, :3], v) + b[:, :, 3]
        out[i, unweighted] = v[unweighted]
    return out


def pose_clip(
    clip: Clip,
    asset: Asset | None = None,
    frames: int | np.ndarray = 8,
    textures: bool = True,
    radius: float | None = None,
    bounds_vertices: int = 2000,
) -> Geometry:
    """The :class:`Geometry` of ``clip`` at ``frames`` (a count spread over the clip, or explicit indices).

    ``asset`` is the clip's asset (from the asset table); it is matched to the clip's joints here. Without
    one, or when it has no skinned mesh, the rig is drawn as bone capsules.
    """
    t = clip.motion.num_frames
    idx = frame_indices(t, frames) if np.isscalar(frames) else np.asarray(frames, dtype=np.int64)
    if idx.size == 0 or idx.min() < 0 or idx.max() >= t:
        raise ValueError(f"{clip.clip_id}: frames {idx.tolist()} outside [0, {t})")
    world = clip.world()
    joints = world[1].astype(np.float32)
    uvs = texture = None
    if asset is not None:
        asset = match_asset(asset, clip)
    if asset is not None and asset.mesh is not None and asset.skin is not None and len(asset.mesh.faces):
        mesh, skin, kind = asset.mesh, asset.skin, "skinned_mesh"
        if textures:
            uvs = gl_uvs(asset)
            texture = load_texture(asset) if uvs is not None else None
    else:
        (mesh, skin), kind = capsule_rig(clip, radius, joints), "bone_capsules"
    verts = _skin_frames(mesh, skin, clip, idx, world)
    # The cameras see the whole clip: a sample of the surface at every frame, plus every joint.
    sub = np.linspace(0, len(mesh.vertices) - 1, min(bounds_vertices, len(mesh.vertices))).astype(np.int64)
    sample = Mesh(mesh.vertices[sub], np.zeros((0, 3), np.int32))
    sample_skin = Skin(skin.joints[sub], skin.weights[sub], skin.num_joints)
    all_frames = frame_indices(t, 256)
    pts = _skin_frames(sample, sample_skin, clip, all_frames, world).reshape(-1, 3)
    bounds_points = np.concatenate([pts, joints.reshape(-1, 3), verts.reshape(-1, 3)])
    return Geometry(verts, mesh.faces, joints[idx], clip.skeleton.parents, idx, kind, bounds_points, uvs, texture)

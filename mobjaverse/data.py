"""The data model: skeleton, motion, skin, mesh, provenance, and the clip and asset records.

Every reader produces these; every stage consumes and returns them. Constructors check the
invariants later stages rely on (docs/conventions.md) and raise :class:`InvalidData` naming the field,
so a bad asset fails once, at ingest, with a reason. Arrays are stored as float32 (indices int32).
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kinematics, quat, topology

#: Quaternion norms within this of 1 are renormalised silently; further off is an error.
UNIT_TOLERANCE = 1e-3


class InvalidData(ValueError):
    """Data that breaks an invariant of the data model. ``reason`` is a short machine-readable code."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.message = message


_checked = threading.local()


@contextmanager
def values_checked():
    """Inside this block (this thread), :class:`Skeleton`, :class:`Motion` and :class:`Clip` take their float
    arrays as checked already: finite, and quaternions unit to float32 rounding, as every array of a clip
    built in this process is. Shapes and parents are still checked. For rebuilding a clip from the row that
    :func:`mobjaverse.records.clip_to_row` made of such a clip (:class:`mobjaverse.records.CheckedRow`): the
    checks would pass and leave every array as it is (the unit normalisation is idempotent: a float32
    rounding of a unit quaternion is within 6e-8 of unit, inside the 4e-7 that is left untouched), so
    skipping them changes nothing but the time (about half of rebuilding a clip at J = 64, T = 256)."""
    before = getattr(_checked, "on", False)
    _checked.on = True
    try:
        yield
    finally:
        _checked.on = before


def _values_checked() -> bool:
    return getattr(_checked, "on", False)


def _array(value, dtype, shape: tuple, name: str) -> np.ndarray:
    """Coerce to a C-contiguous array of ``dtype`` and check ``shape`` (None matches any size)."""
    a = np.ascontiguousarray(np.asarray(value), dtype=dtype)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        raise InvalidData("bad_shape", f"{name} has shape {a.shape}, expected {shape}")
    return a


def _finite(a: np.ndarray, name: str) -> None:
    # a finite sum means finite elements (a NaN or an infinity propagates); a float32 sum may also overflow,
    # so a non-finite one is decided by the float64 sum, which cannot, and is NaN or infinite exactly when an
    # element is
    if a.dtype == np.float32 and np.isfinite(a.sum()):
        return
    total = a.sum(dtype=np.float64) if a.dtype == np.float32 else None
    if (total is not None and np.isfinite(total)) or (total is None and np.all(np.isfinite(a))):
        return
    if not np.all(np.isfinite(a)):
        raise InvalidData("non_finite", f"{name} holds NaN or infinite values")


def _unit(q: np.ndarray, name: str) -> np.ndarray:
    if q.dtype == np.float32 and q.size:
        # Float32 squared norms of four terms are within gamma_4 = 4u / (1 - 4u) (u = 2**-24, so 2.4e-7) of the
        # exact ones relative to |q|^2; within 4e-7 of 1, every exact |q|^2 is within 6.4e-7 of 1 and every norm
        # within 3.2e-7 of 1: inside the float64 test's 4e-7 below, which would return q untouched too.
        n2 = np.einsum("...i,...i->...", q, q)
        if float(np.abs(n2 - 1).max()) <= 4e-7:
            return q
    n = np.sqrt(np.einsum("...i,...i->...", q, q, dtype=np.float64))
    dev = np.abs(n - 1)
    if dev.size == 0 or dev.max() <= 4e-7:
        return q.astype(np.float32, copy=False)  # already unit to float32 rounding: untouched
    bad = dev > UNIT_TOLERANCE
    if np.any(bad):
        raise InvalidData(
            "not_unit_quaternion",
            f"{name}: {int(bad.sum())} quaternions off unit norm (max |n-1| = {float(np.abs(n - 1).max()):.3g})",
        )
    # Leave already-unit values (to float32 rounding) untouched, so that a record read back is bit-identical.
    n = np.where(np.abs(n - 1) > 4e-7, n, 1.0)
    return (q / n[..., None]).astype(np.float32)


def check_parents(parents: np.ndarray, name: str = "parents") -> np.ndarray:
    """Validate a parent array: one root at index 0, each parent before its child."""
    p = _array(parents, np.int32, (None,), name)
    if len(p) == 0:
        raise InvalidData("empty_skeleton", "skeleton has no joints")
    if p[0] != -1:
        raise InvalidData("bad_root", f"{name}[0] is {p[0]}, expected -1")
    if len(p) > 1:
        rest = p[1:]
        idx = np.arange(1, len(p))
        if np.any(rest < 0):
            raise InvalidData("multiple_roots", f"{int((rest < 0).sum()) + 1} roots")
        if np.any(rest >= idx):
            raise InvalidData("not_topologically_sorted", f"{name} has a parent at or after its child")
    return p


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A rooted tree of joints with its rest pose in model space.

    Attributes:
        parents: ``(J,)`` int32, topologically sorted, ``parents[0] == -1``.
        rest_rotations: ``(J, 4)`` rest global orientations ``m`` (w, x, y, z).
        rest_positions: ``(J, 3)`` rest global positions ``p`` in metres, Y up.
        joint_names: optional names; nothing may depend on them.
    """

    parents: np.ndarray
    rest_rotations: np.ndarray
    rest_positions: np.ndarray
    joint_names: tuple[str, ...] | None = None

    def __post_init__(self):
        p = check_parents(self.parents)
        j = len(p)
        rr = _array(self.rest_rotations, np.float32, (j, 4), "rest_rotations")
        rp = _array(self.rest_positions, np.float32, (j, 3), "rest_positions")
        if not _values_checked():
            _finite(rr, "rest_rotations")
            _finite(rp, "rest_positions")
            rr = _unit(rr, "rest_rotations")
        object.__setattr__(self, "parents", p)
        object.__setattr__(self, "rest_rotations", rr)
        object.__setattr__(self, "rest_positions", rp)
        if self.joint_names is not None:
            names = tuple(str(n) for n in self.joint_names)
            if len(names) != j:
                raise InvalidData("bad_shape", f"{len(names)} joint names for {j} joints")
            object.__setattr__(self, "joint_names", names)

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    @functools.cached_property
    def topology_hash(self) -> str:
        return topology.topology_hash(self.parents)

    @functools.cached_property
    def rig_hash(self) -> str:
        return topology.rig_hash(self.parents, self.rest_positions, self.rest_rotations)

    @property
    def depths(self) -> np.ndarray:
        return topology.joint_depths(self.parents)

    def extent(self) -> float:
        """Largest bounding-box side of the rest joints, in metres (1.0 for a degenerate skeleton)."""
        e = float(np.ptp(self.rest_positions, axis=0).max()) if self.num_joints > 1 else 0.0
        return e if e > 0 else 1.0

    def subset(self, keep: np.ndarray) -> Skeleton:
        """The skeleton restricted to ``keep`` (sorted joint indices), re-parenting to kept ancestors."""
        keep = np.asarray(keep)
        new_index = -np.ones(self.num_joints, dtype=np.int64)
        new_index[keep] = np.arange(len(keep))
        parents = []
        for j in keep:
            p = self.parents[j]
            while p >= 0 and new_index[p] < 0:
                p = self.parents[p]
            parents.append(-1 if p < 0 else new_index[p])
        names = None if self.joint_names is None else tuple(self.joint_names[j] for j in keep)
        return Skeleton(np.array(parents), self.rest_rotations[keep], self.rest_positions[keep], names)


@dataclass(frozen=True, eq=False)
class Motion:
    """Per-frame local pose ``B_t = (R_t, O_t)`` at one frame rate.

    Attributes:
        fps: frames per second of these arrays.
        rotations: ``(T, J, 4)`` local rotations relative to the rest frame (w, x, y, z).
        offsets: ``(T, J, 3)`` elastic offsets in each joint's rest frame, metres.
    """

    fps: float
    rotations: np.ndarray
    offsets: np.ndarray

    def __post_init__(self):
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InvalidData("bad_fps", f"fps must be positive, got {self.fps}")
        r = _array(self.rotations, np.float32, (None, None, 4), "rotations")
        o = _array(self.offsets, np.float32, (r.shape[0], r.shape[1], 3), "offsets")
        if r.shape[0] == 0:
            raise InvalidData("no_frames", "motion has no frames")
        if not _values_checked():
            _finite(r, "rotations")
            _finite(o, "offsets")
            r = _unit(r, "rotations")
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "rotations", r)
        object.__setattr__(self, "offsets", o)

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def num_joints(self) -> int:
        return self.rotations.shape[1]

    @classmethod
    def rest(cls, num_joints: int, num_frames: int = 1, fps: float = 30.0) -> Motion:
        """The rest pose held for ``num_frames``."""
        return cls(fps, quat.identity((num_frames, num_joints)), np.zeros((num_frames, num_joints, 3), np.float32))


@dataclass(frozen=True, eq=False)
class Skin:
    """Sparse per-vertex linear-blend-skinning weights.

    Attributes:
        joints: ``(N, K)`` int32 joint index of each influence.
        weights: ``(N, K)`` float32 weights; rows with any non-zero weight are normalised to sum 1.
        num_joints: J, for :attr:`joint_weight`.
    """

    joints: np.ndarray
    weights: np.ndarray
    num_joints: int

    def __post_init__(self):
        j = _array(self.joints, np.int32, (None, None), "skin joints")
        w = _array(self.weights, np.float32, j.shape, "skin weights")
        _finite(w, "skin weights")
        if np.any(w < 0):
            raise InvalidData("negative_weight", "skin has negative weights")
        used = w > 0
        if np.any(used & ((j < 0) | (j >= self.num_joints))):
            raise InvalidData("bad_joint_index", f"skin names a joint outside [0, {self.num_joints})")
        j = np.where(used, j, 0).astype(np.int32)
        s = w.sum(-1, keepdims=True)
        w = np.where(s > 0, w / np.where(s > 0, s, 1), 0).astype(np.float32)
        object.__setattr__(self, "joints", j)
        object.__setattr__(self, "weights", w)

    @property
    def joint_weight(self) -> np.ndarray:
        """``(J,)`` total weight of each joint over all vertices."""
        return np.bincount(self.joints.ravel(), self.weights.ravel(), minlength=self.num_joints).astype(np.float32)

    @classmethod
    def from_dense(cls, dense: np.ndarray, max_influences: int = 8) -> Skin:
        """From an ``(N, J)`` weight matrix, keeping the ``max_influences`` largest per vertex."""
        dense = np.asarray(dense, dtype=np.float32)
        k = min(max_influences, dense.shape[1])
        idx = np.argsort(-dense, axis=1)[:, :k]
        return cls(idx, np.take_along_axis(dense, idx, axis=1), dense.shape[1])


@dataclass(frozen=True)
class TextureRef:
    """A texture: a file path relative to the source (``uri``) or embedded bytes, never both absent."""

    uri: str | None = None
    data: bytes | None = None
    mime: str | None = None
    name: str | None = None


@dataclass(frozen=True, eq=False)
class Mesh:
    """Triangle mesh in the rest pose, model space (Y up, metres).

    Attributes:
        vertices: ``(N, 3)`` float32.
        faces: ``(F, 3)`` int32 vertex indices.
        uvs: optional ``(N, 2)`` per-vertex texture coordinates.
        textures: images the materials use.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None = None
    textures: tuple[TextureRef, ...] = ()

    def __post_init__(self):
        v = _array(self.vertices, np.float32, (None, 3), "vertices")
        f = _array(self.faces, np.int32, (None, 3), "faces")
        _finite(v, "vertices")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InvalidData("bad_face_index", f"faces index outside [0, {len(v)})")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.uvs is not None:
            object.__setattr__(self, "uvs", _array(self.uvs, np.float32, (len(v), 2), "uvs"))
        object.__setattr__(self, "textures", tuple(self.textures))


@dataclass(frozen=True)
class Provenance:
    """Where a record came from."""

    source_path: str
    sha256: str
    source_format: str
    licence: str | None = None
    source_fps: float | None = None


@dataclass(frozen=True, eq=False)
class Clip:
    """One animation of one skeleton: the row of the clip table.

    Attributes:
        clip_id: unique, stable id (``<asset_id>/<index>``).
        asset_id: the asset (skeleton + mesh + skin) it animates.
        clip_name: the source's name for the animation, or a generated one.
        joint_skin_weight: ``(J,)`` total skin weight per joint (zeros where the asset has no skin).
        meta: free-form extras carried along (category, source frames, standardisation, split, ...).
    """

    clip_id: str
    asset_id: str
    clip_name: str
    skeleton: Skeleton
    motion: Motion
    provenance: Provenance
    joint_skin_weight: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.motion.num_joints != self.skeleton.num_joints:
            raise InvalidData(
                "bad_shape", f"motion has {self.motion.num_joints} joints, skeleton {self.skeleton.num_joints}"
            )
        w = self.joint_skin_weight
        w = np.zeros(self.skeleton.num_joints, np.float32) if w is None else w
        w = _array(w, np.float32, (self.skeleton.num_joints,), "joint_skin_weight")
        if not _values_checked():
            _finite(w, "joint_skin_weight")
        object.__setattr__(self, "joint_skin_weight", w)

    @property
    def has_skin(self) -> bool:
        return bool(np.any(self.joint_skin_weight > 0))

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """Posed global orientations ``(T, J, 4)`` and positions ``(T, J, 3)`` by elastic FK (float64)."""
        s, m = self.skeleton, self.motion
        return kinematics.forward(s.parents, s.rest_rotations, s.rest_positions, m.rotations, m.offsets)

    def replace(self, **changes) -> Clip:
        """A copy with fields replaced (``meta`` is merged, not replaced, when given as ``meta_update``)."""
        update = changes.pop("meta_update", None)
        if update is not None:
            changes["meta"] = {**self.meta, **update}
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Asset:
    """A rig with its surface: the row of the asset table."""

    asset_id: str
    skeleton: Skeleton
    provenance: Provenance
    mesh: Mesh | None = None
    skin: Skin | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.skin is not None:
            if self.mesh is None or len(self.skin.joints) != len(self.mesh.vertices):
                n = None if self.mesh is None else len(self.mesh.vertices)
                raise InvalidData("bad_shape", f"skin has {len(self.skin.joints)} vertices, mesh {n}")
            if self.skin.num_joints != self.skeleton.num_joints:
                raise InvalidData(
                    "bad_shape", f"skin is over {self.skin.num_joints} joints, skeleton {self.skeleton.num_joints}"
                )

    @property
    def joint_skin_weight(self) -> np.ndarray:
        if self.skin is None:
            return np.zeros(self.skeleton.num_joints, np.float32)
        return self.skin.joint_weight


#: Where a stored asset's UV origin can be: OpenGL's (``v = 0`` is the image's bottom row) or glTF's (its top row).
UV_ORIGINS = ("bottom_left", "top_left")
#: Source formats whose UVs are stored with the origin at the top left when ``asset.meta`` does not say.
TOP_LEFT_UV_FORMATS = frozenset({"gltf", "glb"})


def uv_origin(asset: Asset) -> str:
    """The origin of ``asset.mesh.uvs`` as stored: ``asset.meta["uv_origin"]``, else guessed by source format.

    Stored UVs keep the source's own convention (docs/conventions.md, "Texture coordinates"): a reader or stage
    that writes UVs may name it in ``meta["uv_origin"]``; otherwise glTF/GLB sources are ``top_left`` and every
    other source ``bottom_left``.
    """
    origin = asset.meta.get("uv_origin")
    if origin in UV_ORIGINS:
        return origin
    return "top_left" if asset.provenance.source_format.lower() in TOP_LEFT_UV_FORMATS else "bottom_left"


def uvs_with_origin(asset: Asset, origin: str) -> np.ndarray | None:
    """``(N, 2)`` float32 copy of the mesh's UVs with their origin at ``origin`` (``v' = 1 - v`` across), or None."""
    if origin not in UV_ORIGINS:
        raise ValueError(f"uv origin {origin!r} is not one of {UV_ORIGINS}")
    if asset.mesh is None or asset.mesh.uvs is None:
        return None
    uv = np.array(asset.mesh.uvs, dtype=np.float32)
    if uv_origin(asset) != origin:
        uv[:, 1] = 1.0 - uv[:, 1]
    return uv


@dataclass
class ReadResult:
    """What a reader returns for one source file: its assets and the clips that animate them."""

    assets: list[Asset] = field(default_factory=list)
    clips: list[Clip] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

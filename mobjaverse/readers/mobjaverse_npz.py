"""Reader for the public Mobjaverse release: ``mobjaverse/<6-digit id>/raw_data.npz`` plus its ``datalist``.

Mapping (docs/conventions.md; docs/readers-bvh-npz.md has the whole contract):

- ``matrix_local (J,4,4)`` -> rest frames ``(m, p)``; ``matrix_basis (T,J,4,4)`` -> ``(r, o)``: rotation part
  ``r``, translation part ``o`` (scale in either is dropped with a warning). The authors' FK
  ``G[i] = G[p] · L[p]⁻¹ · L[i] · B[i]`` is docs/conventions.md's FK, so this is exact.
- ``matrix_world`` (the armature object's transform, rotation + uniform scale + translation) is applied,
  then Blender's Z up is mapped to Y up: ``(x, y, z) -> (x, z, -y)``. Offsets scale with the world scale.
- The mesh: ``vertices`` are in Blender world space (the authors bake each mesh object's transform), so only
  the axis map applies (``mesh_space="armature"`` applies ``matrix_world`` too). ``uvs (3F,2)`` are per face
  corner; vertices whose corners disagree are split (positions and skin copied), the copies' source indices
  kept in ``Asset.meta["split_vertex_source"]``: lossless, and ``uvs`` stay per vertex.
- ``skin (N,J)`` -> :meth:`Skin.from_dense` keeping every non-zero influence.
- No fps in the release: 30 is assumed (``Provenance.source_fps``), resampled to ``fps`` if it differs.

Loading treats the file as untrusted: ``np.load(allow_pickle=False)`` first; a member holding an object array
is unpickled by :class:`RestrictedUnpickler`, which builds only numpy arrays, dtypes and scalars (and the
plain values pickle opcodes make), never any other class or callable, builtins included: a pickle that
names ``bytearray`` or ``range`` to allocate gigabytes from a few bytes is refused as ``unsafe_pickle``.
"""

from __future__ import annotations

import ast
import builtins
import importlib
import io
import logging
import os
import pickle
import re
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from mobjaverse_schemas import TRAIN, VAL_SEEN, VAL_UNSEEN

from .. import quat
from ..data import Asset, Clip, InvalidData, Mesh, Motion, Provenance, ReadResult, Skeleton, Skin, TextureRef
from ..quat import Z_UP_TO_Y_UP
from .base import DEFAULT_LIMITS, IngestError, Limits, asset_id, check_file, clip_id, frame_times, sha256_file
from .bvh import resample_local

log = logging.getLogger(__name__)

RELEASE_FPS = 30.0
REQUIRED_KEYS = ("parents", "matrix_local", "matrix_basis")
#: datalist files: (sub-folder, file-name suffix, split)
SPLIT_FILES = (
    ("train", "_128.txt", TRAIN),
    ("validate", "_seen_128.txt", VAL_SEEN),
    ("validate", "_unseen_128.txt", VAL_UNSEEN),
)
MAX_LIST_BYTES = 64 << 20
#: Parsed datalists per release root: ``{root: {id: (category, split)}}``, so a batch parses each once.
_DATALISTS: dict[str, dict[str, tuple[str, str]]] = {}
#: Builtins a release file's pickles may name: none. Lists, dicts, tuples, strings, bytes, numbers and None
#: are pickle opcodes, not classes, and numpy's object arrays need only ``_reconstruct``, ``scalar``,
#: ``ndarray`` and ``dtype``. Callables such as ``bytearray``, ``range`` or ``list`` would let a few bytes of
#: pickle ask for gigabytes (``bytearray(1 << 33)``, ``list(range(10**9))``), so none is found.
_SAFE_BUILTINS: frozenset[str] = frozenset()


def _multiarray():
    try:
        return importlib.import_module("numpy._core.multiarray")
    except ImportError:  # numpy < 2
        return importlib.import_module("numpy.core.multiarray")


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays (object arrays of None, strings, numbers, lists, dicts) and nothing else."""

    def find_class(self, module: str, name: str):
        if module in ("numpy.core.multiarray", "numpy._core.multiarray") and name in ("_reconstruct", "scalar"):
            return getattr(_multiarray(), name)
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module == "builtins" and name in _SAFE_BUILTINS:
            return getattr(builtins, name)
        raise pickle.UnpicklingError(f"refused to load {module}.{name}")


def _object_member(zf: zipfile.ZipFile, member: str, path) -> np.ndarray:
    """An object-dtype ``.npy`` member, read with :class:`RestrictedUnpickler`."""
    with zf.open(member) as f:
        magic = f.read(8)
        if magic[:6] != b"\x93NUMPY":
            raise IngestError("parse_error", f"member {member!r} is not a .npy array", path)
        size = 2 if magic[6] == 1 else 4
        (hlen,) = struct.unpack("<H" if size == 2 else "<I", f.read(size))
        try:
            header = ast.literal_eval(f.read(hlen).decode("latin1"))
        except (ValueError, SyntaxError) as e:
            raise IngestError("parse_error", f"member {member!r} has a bad header", path) from e
        if not isinstance(header, dict) or header.get("descr") != "|O":
            raise IngestError("parse_error", f"member {member!r} is neither a plain nor an object array", path)
        try:
            value = RestrictedUnpickler(io.BytesIO(f.read())).load()
        except pickle.UnpicklingError as e:
            raise IngestError("unsafe_pickle", f"member {member!r}: {e}", path) from e
        except Exception as e:
            raise IngestError("parse_error", f"member {member!r} does not unpickle: {type(e).__name__}", path) from e
    if not isinstance(value, np.ndarray):
        raise IngestError("unsafe_pickle", f"member {member!r} holds a {type(value).__name__}, not an array", path)
    return value


def _check_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, limits: Limits, path) -> None:
    """Refuse a ``.npy`` member whose header claims more bytes than it holds (numpy would allocate the claim
    before reading: a megabyte of zip can claim gigabytes) or more than ``limits`` allow."""
    if not info.filename.endswith(".npy"):
        return
    with zf.open(info) as f:
        try:
            version = np.lib.format.read_magic(f)
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, dtype = reader(f)
        except (ValueError, SyntaxError, EOFError) as e:
            raise IngestError("parse_error", f"member {info.filename!r} has a bad .npy header: {e}", path) from e
        header = f.tell()
    if dtype.hasobject:
        return  # object arrays are unpickled from what the member holds, never from a claimed size
    claimed = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if claimed > limits.max_file_bytes:
        raise IngestError(
            "too_large",
            f"member {info.filename!r} claims a {claimed}-byte array (shape {shape}), "
            f"above the limit of {limits.max_file_bytes}",
            path,
        )
    if claimed != info.file_size - header:
        raise IngestError(
            "parse_error",
            f"member {info.filename!r} claims {claimed} bytes of data (shape "
            f"{shape}) but holds {info.file_size - header}",
            path,
        )


def load_npz(path: str | os.PathLike, limits: Limits = DEFAULT_LIMITS) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, safely (see the module docstring); 0-d object arrays stay arrays."""
    path = Path(path)
    check_file(path, limits)
    if not zipfile.is_zipfile(path):
        raise IngestError("parse_error", "not an npz (zip) archive", path)
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            total = sum(i.file_size for i in infos)
            if total > limits.max_file_bytes:
                raise IngestError("too_large", f"{total} bytes uncompressed exceeds {limits.max_file_bytes}", path)
            for info in infos:
                _check_member(zf, info, limits, path)
            with np.load(path, allow_pickle=False) as npz:
                out = {}
                for key in npz.files:
                    try:
                        out[key] = npz[key]
                    except ValueError as e:
                        if "allow_pickle" not in str(e):
                            raise IngestError("parse_error", f"member {key!r}: {e}", path) from e
                        out[key] = _object_member(zf, key + ".npy", path)
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise IngestError("parse_error", f"unreadable npz: {e}", path) from e
    return out


def find_release_root(path: str | os.PathLike) -> Path | None:
    """The nearest folder above ``path`` that holds both ``datalist/`` and ``mobjaverse/``."""
    for d in Path(path).resolve().parents:
        if (d / "datalist").is_dir() and (d / "mobjaverse").is_dir():
            return d
    return None


def load_datalist(root: str | os.PathLike) -> dict[str, tuple[str, str]]:
    """``{id: (category, split)}`` from ``root/datalist/mobjaverse``; cached per root (see :data:`_DATALISTS`)."""
    key = str(Path(root).resolve())
    if key in _DATALISTS:
        return _DATALISTS[key]
    table: dict[str, tuple[str, str]] = {}
    base = Path(key) / "datalist" / "mobjaverse"
    for folder, suffix, split in SPLIT_FILES:
        for f in sorted((base / folder).glob(f"*{suffix}")) if (base / folder).is_dir() else []:
            category = f.name[: -len(suffix)]  # "*_seen_128.txt" does not match "<cat>_unseen_128.txt"
            if f.stat().st_size > MAX_LIST_BYTES:
                log.warning("%s: skipped, larger than %d bytes", f, MAX_LIST_BYTES)
                continue
            for line in f.read_text(errors="replace").splitlines():
                ident = line.strip().rstrip("/").rsplit("/", 1)[-1]
                if not ident:
                    continue
                if ident in table and table[ident] != (category, split):
                    log.warning("%s: id %s is also listed as %s; keeping the first", f, ident, table[ident])
                    continue
                table[ident] = (category, split)
    _DATALISTS[key] = table
    return table


def clear_datalist_cache() -> None:
    _DATALISTS.clear()


def iter_release(root: str | os.PathLike):
    """The ``raw_data.npz`` paths of a release folder, sorted by id."""
    yield from sorted((Path(root) / "mobjaverse").glob("*/raw_data.npz"))


def _item(d: dict[str, np.ndarray], key: str):
    """A member with 0-d object arrays unwrapped (None stays None); absent keys give None."""
    v = d.get(key)
    if isinstance(v, np.ndarray) and v.dtype == object and v.ndim == 0:
        return v.item()
    return v


def _jsonable(v, limit: int = 100_000):
    """A JSON-friendly copy of small metadata values (large arrays become a shape note)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        if v.size > limit:
            return {"omitted_array_shape": list(v.shape), "dtype": str(v.dtype)}
        return [_jsonable(x, limit) for x in v.tolist()] if v.dtype == object else v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x, limit) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x, limit) for k, x in v.items()}
    if isinstance(v, (bytes, bytearray)):
        return {"omitted_bytes": len(v)}
    return repr(v)[:200]


def _png(img: np.ndarray) -> bytes:
    """A uint8 image ``(H, W)`` or ``(H, W, 1..4)`` as PNG bytes (lossless, no dependency)."""
    img = img if img.ndim == 3 else img[..., None]
    h, w, c = img.shape
    colour = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    head = struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", head) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


def split_corner_uvs(faces: np.ndarray, corner_uvs: np.ndarray, num_vertices: int):
    """Per-vertex UVs from per-corner ones, splitting vertices whose corners disagree.

    Args:
        faces: ``(F, 3)`` vertex indices.
        corner_uvs: ``(3F, 2)`` UV of each face corner, in face order.
        num_vertices: N.

    Returns:
        ``(faces', uvs' (N + E, 2), source (E,))``: new faces, per-vertex UVs, and the original vertex of each of
        the E appended copies. ``uvs'[faces'.ravel()] == corner_uvs`` bit for bit.
    """
    uv = np.ascontiguousarray(corner_uvs, dtype=np.float32)
    keys = np.column_stack([faces.ravel().astype(np.int64), uv.view(np.uint32).astype(np.int64)])
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    first = np.r_[True, uniq[1:, 0] != uniq[:-1, 0]]
    new_index = np.where(first, uniq[:, 0], num_vertices + np.cumsum(~first) - 1)
    out_uv = np.zeros((num_vertices + int((~first).sum()), 2), np.float32)
    out_uv[new_index] = uniq[:, 1:].astype(np.uint32).view(np.float32)
    return new_index[inv.ravel()].reshape(-1, 3).astype(np.int32), out_uv, uniq[~first, 0].astype(np.int64)


def _rigid(mats: np.ndarray, what: str, warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation of ``(..., 4, 4)`` matrices, warning about scale that is dropped."""
    t, q, s = quat.decompose_matrix(mats)
    bad = np.abs(s - 1) > 1e-4
    if np.any(bad):
        warnings.append(
            f"{what}: scale dropped in {int(bad.any(-1).sum())} matrices (max |s-1| = "
            f"{float(np.abs(s - 1).max()):.3g})"
        )
    return t, q


def _world(matrix_world, warnings: list[str]):
    """The armature's world transform followed by Z up -> Y up, as (scale, rotation quat, translation)."""
    w = np.eye(4) if matrix_world is None else np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)
    full = np.eye(4)
    full[:3, :3] = Z_UP_TO_Y_UP
    full = full @ w
    sv = np.linalg.svd(full[:3, :3], compute_uv=False)
    scale = float(sv.mean())
    if sv.max() - sv.min() > 1e-5 * scale:
        warnings.append(f"matrix_world has non-uniform scale {sv.round(6).tolist()}; its mean is used")
    if np.linalg.det(full[:3, :3]) < 0:
        warnings.append("matrix_world mirrors; the reflection is dropped")
    return scale, quat.from_matrix(full[:3, :3] / scale), full[:3, 3].copy()


def _mesh(d: dict, to_y_up, limits: Limits, path, warnings: list[str], num_joints: int):
    """Mesh, skin and mesh metadata; ``to_y_up`` maps ``(N, 3)`` source vertices to ours."""
    verts, faces = _item(d, "vertices"), _item(d, "faces")
    if verts is None or faces is None:
        return None, None, {}
    verts = np.asarray(verts, np.float64).reshape(-1, 3)
    faces = np.asarray(faces).reshape(-1, 3).astype(np.int64)
    limits.check("vertices", len(verts), path)
    limits.check("faces", len(faces), path)
    if not np.all(np.isfinite(verts)):
        raise IngestError("non_finite", "vertices hold NaN or infinity", path)
    n, meta = len(verts), {}
    skin_dense = _item(d, "skin")
    if skin_dense is not None:
        skin_dense = np.asarray(skin_dense, np.float32)
        if skin_dense.shape != (n, num_joints):
            warnings.append(f"skin has shape {skin_dense.shape}, expected {(n, num_joints)}; dropped")
            skin_dense = None
    uvs, corner = None, _item(d, "uvs")
    if corner is not None:
        corner = np.asarray(corner, np.float32)
        if corner.shape != (3 * len(faces), 2) or not np.all(np.isfinite(corner)):
            warnings.append(f"uvs of shape {corner.shape} are not finite per-corner (3F, 2) UVs; dropped")
        else:
            faces, uvs, source = split_corner_uvs(faces, corner, n)
            if len(source):
                verts = np.concatenate([verts, verts[source]])
                skin_dense = None if skin_dense is None else np.concatenate([skin_dense, skin_dense[source]])
                meta["split_vertex_source"] = source.tolist()
                meta["num_source_vertices"] = n
    colours = _item(d, "_vertex_colors")
    if isinstance(colours, np.ndarray) and colours.dtype != object and len(colours) == n:
        extra = meta.get("split_vertex_source", [])
        meta["vertex_colors"] = np.concatenate([colours, colours[extra]]).tolist() if extra else colours.tolist()
    textures = []
    tex = _item(d, "texture")
    if isinstance(tex, np.ndarray) and tex.dtype == np.uint8 and tex.ndim in (2, 3) and tex.shape[-1] <= 4:
        textures.append(TextureRef(data=_png(tex), mime="image/png", name="texture"))
    elif isinstance(tex, np.ndarray) and tex.dtype != object and tex.size:
        buf = io.BytesIO()
        np.save(buf, tex, allow_pickle=False)
        textures.append(TextureRef(data=buf.getvalue(), mime="application/x-npy", name="texture"))
    elif tex is not None:
        meta["texture"] = _jsonable(tex)
    skin = None
    if skin_dense is not None:
        if np.any(skin_dense < 0) or not np.all(np.isfinite(skin_dense)):
            raise IngestError("invalid_data", "skin weights are negative or not finite", path)
        sums = skin_dense.sum(1)
        off = (sums > 0) & (np.abs(sums - 1) > 1e-3)
        if np.any(off):
            warnings.append(f"{int(off.sum())} vertices' skin weights do not sum to 1; normalised")
        skin = Skin.from_dense(skin_dense, max_influences=max(1, int((skin_dense > 0).sum(1).max(initial=0))))
    mesh = Mesh(to_y_up(verts), faces, uvs, tuple(textures))
    return mesh, skin, meta


def read_npz(
    path: str | os.PathLike,
    *,
    fps: float = RELEASE_FPS,
    limits: Limits = DEFAULT_LIMITS,
    release_root: str | os.PathLike | None = None,
    mesh_space: str = "world",
) -> ReadResult:
    """Read one ``raw_data.npz`` of the public Mobjaverse release as one asset and one clip.

    Args:
        path: the npz file, normally ``<root>/mobjaverse/<id>/raw_data.npz``.
        fps: target frame rate (the release is taken to be 30 fps).
        limits: caps on joints, frames, vertices, faces and bytes.
        release_root: the folder holding ``datalist/`` and ``mobjaverse/``; found by walking up when None.
        mesh_space: ``world`` (vertices already in Blender world space) or ``armature`` (apply matrix_world).

    Raises:
        IngestError: ``not_mobjaverse_npz``, ``unsafe_pickle``, ``parse_error``, ``non_finite``, ``too_large``,
            ``invalid_data``, ``no_animation``.
    """
    path = Path(path)
    if mesh_space not in ("world", "armature"):
        raise ValueError(f"mesh_space must be world or armature, got {mesh_space!r}")
    d = load_npz(path, limits)
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing:
        raise IngestError("not_mobjaverse_npz", f"no {', '.join(missing)} (keys: {sorted(d)[:12]})", path)
    warnings: list[str] = []
    try:
        parents = np.asarray(_item(d, "parents")).astype(np.int64).reshape(-1)
        local = np.asarray(_item(d, "matrix_local"), np.float64).reshape(-1, 4, 4)
        basis = _item(d, "matrix_basis")
        if basis is None:
            raise IngestError("no_animation", "matrix_basis is empty", path)
        basis = np.asarray(basis, np.float64)
        basis = basis.reshape((1,) if basis.ndim == 3 else (-1,) + basis.shape[-3:])
        world_m = _item(d, "matrix_world")
    except (ValueError, TypeError) as e:
        raise IngestError("parse_error", f"bad skeleton arrays: {e}", path) from e
    j = len(parents)
    limits.check("joints", j, path)
    limits.check("frames", len(basis), path)
    if local.shape[0] != j or basis.shape[1:] != (j, 4, 4):
        raise IngestError(
            "parse_error", f"matrix_local {local.shape} / matrix_basis {basis.shape} for {j} joints", path
        )
    for name, a in (("matrix_local", local), ("matrix_basis", basis), ("matrix_world", world_m)):
        if a is not None and not np.all(np.isfinite(np.asarray(a, np.float64))):
            raise IngestError("non_finite", f"{name} holds NaN or infinity", path)

    scale, q_w, t_w = _world(world_m, warnings)
    t_l, q_l = _rigid(local, "matrix_local", warnings)
    t_b, q_b = _rigid(basis, "matrix_basis", warnings)
    rest_pos = scale * quat.rotate(q_w, t_l) + t_w
    rest_rot = quat.mul(q_w, q_l)
    offsets = scale * t_b
    times = frame_times(0.0, (len(basis) - 1) / RELEASE_FPS, fps)
    rot, offsets, src_frames = resample_local(q_b, offsets, RELEASE_FPS, times)

    ident = path.parent.name if re.fullmatch(r"\d{6}", path.parent.name) else None
    names = _item(d, "joint_names")
    names = None if names is None else [str(n) for n in np.asarray(names).reshape(-1)]
    if names is not None and (len(names) != j or all(n.lower() == "none" for n in names)):
        names = None
    if mesh_space == "world":
        to_y_up = lambda v: v @ Z_UP_TO_Y_UP.T  # noqa: E731
    else:
        to_y_up = lambda v: scale * quat.rotate(q_w, v) + t_w  # noqa: E731
    sha = sha256_file(path)
    prov = Provenance(str(path), sha, "mobjaverse_npz", None, RELEASE_FPS)
    aid = asset_id(sha)
    try:
        skel = Skeleton(parents.astype(np.int32), rest_rot, rest_pos, names)
        mesh, skin, mesh_meta = _mesh(d, to_y_up, limits, path, warnings, j)
        meta = {"mobjaverse_id": ident, "world_scale": scale, "fps_assumed": True, "axis_map": "x,z,-y"}
        root = Path(release_root) if release_root is not None else find_release_root(path)
        if root is not None and ident is not None:
            entry = load_datalist(root).get(ident)
            if entry is None:
                warnings.append(f"id {ident} is in no datalist file under {root}")
            else:
                meta.update(category=entry[0], category_inferred=False, split=entry[1])
        for key in (
            "armature_name",
            "mesh_names",
            "vertex_bias",
            "face_bias",
            "lengths",
            "texture_slot",
            "have_texture",
            "cls",
            "path",
            "meta",
        ):
            if _item(d, key) is not None:
                mesh_meta[key] = _jsonable(_item(d, key))
        asset = Asset(aid, skel, prov, mesh, skin, {**mesh_meta, "mobjaverse_id": ident})
        name = mesh_meta.get("armature_name")
        clip_name = name if isinstance(name, str) and name else (ident or path.parent.name)
        clip = Clip(
            clip_id(aid, 0),
            aid,
            clip_name,
            skel,
            Motion(fps, rot, offsets),
            prov,
            asset.joint_skin_weight,
            {**meta, "source_frames": src_frames},
        )
    except InvalidData as e:
        raise IngestError("invalid_data", f"{e.reason}: {e.message}", path) from e
    for w in warnings:
        log.warning("%s: %s", path, w)
    return ReadResult([asset], [clip], warnings)

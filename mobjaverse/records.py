"""Conversion between the data model (:mod:`mobjaverse.data`) and table rows (:mod:`mobjaverse_schemas`).

Rows are plain dicts: scalars as Python values, arrays as numpy (raw bytes on the way to Arrow).
``decode`` turns the binary columns of a row back into shaped numpy arrays without copying.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from mobjaverse_schemas import array_columns

from .data import Asset, Clip, Mesh, Motion, Provenance, Skeleton, Skin, TextureRef, values_checked

#: Binary columns: dtype and shape as a function of the row's scalar columns, from the schemas' field metadata.
ARRAY_COLUMNS: dict[str, tuple[str, tuple[str, ...]]] = array_columns()

#: Clip ``meta`` keys that have their own column; everything else goes to ``meta_json``.
_CLIP_META_COLUMNS = ("category", "category_inferred", "category_source", "split", "source_frames")


def _blob(a: np.ndarray | None, dtype: str) -> bytes | None:
    if a is None:
        return None
    return np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def shape_of(row: dict[str, Any], column: str) -> tuple[int, ...]:
    _, dims = ARRAY_COLUMNS[column]
    return tuple(int(d) if d.isdigit() else int(row[d]) for d in dims)


def decode_array(row: dict[str, Any], column: str) -> np.ndarray | None:
    """The shaped array of a binary column (a read-only view of the row's bytes)."""
    value = row.get(column)
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return value.reshape(shape_of(row, column))
    dtype, _ = ARRAY_COLUMNS[column]
    return np.frombuffer(value, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape_of(row, column))


def decode(row: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``row`` whose binary columns are shaped numpy arrays."""
    out = dict(row)
    for col in ARRAY_COLUMNS:
        if col in out:
            out[col] = decode_array(row, col)
    return out


def _skeleton_columns(s: Skeleton) -> dict[str, Any]:
    return {
        "num_joints": s.num_joints,
        "joint_names": list(s.joint_names) if s.joint_names is not None else [""] * s.num_joints,
        "parents": s.parents.tolist(),
        "rest_positions": _blob(s.rest_positions, "float32"),
        "rest_rotations": _blob(s.rest_rotations, "float32"),
        "topology_hash": s.topology_hash,
        "rig_hash": s.rig_hash,
    }


def _skeleton_from(row: dict[str, Any]) -> Skeleton:
    names = row.get("joint_names")
    names = tuple(names) if names is not None and any(names) else None
    skel = Skeleton(
        np.asarray(row["parents"], np.int32),
        decode_array(row, "rest_rotations"),
        decode_array(row, "rest_positions"),
        names,
    )
    for key in ("topology_hash", "rig_hash"):  # written from these very arrays: no need to hash them again
        if isinstance(row.get(key), str):
            skel.__dict__[key] = row[key]
    return skel


def clip_to_row(clip: Clip) -> dict[str, Any]:
    """The clip table row of ``clip``."""
    meta = dict(clip.meta)
    extra = {k: v for k, v in meta.items() if k not in _CLIP_META_COLUMNS}
    frames = meta.get("source_frames")
    p = clip.provenance
    return {
        "clip_id": clip.clip_id,
        "asset_id": clip.asset_id,
        "source_path": p.source_path,
        "source_format": p.source_format,
        "clip_name": clip.clip_name,
        "fps": clip.motion.fps,
        "source_fps": p.source_fps,
        "num_frames": clip.motion.num_frames,
        **_skeleton_columns(clip.skeleton),
        "rotations": _blob(clip.motion.rotations, "float32"),
        "offsets": _blob(clip.motion.offsets, "float32"),
        "joint_skin_weight": _blob(clip.joint_skin_weight, "float32"),
        "sha256": p.sha256,
        "licence": p.licence,
        "category": meta.get("category"),
        "category_inferred": meta.get("category_inferred"),
        "category_source": meta.get("category_source"),
        "split": meta.get("split"),
        "source_frames": None if frames is None else _blob(np.asarray(frames), "int32"),
        "meta_json": json.dumps(extra, sort_keys=True, default=_json_default) if extra else None,
    }


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


class CheckedRow(dict):
    """A clip row that :func:`clip_to_row` made, in this process, of a :class:`Clip` (whose arrays were checked
    when it was built), unchanged since: :func:`row_to_clip` rebuilds it without checking the values again
    (:func:`mobjaverse.data.values_checked`). What a curation stage hands the next one in a fused task;
    a row read from a table is never one."""

    __slots__ = ()


def row_to_clip(row: dict[str, Any], checked: bool = False) -> Clip:
    """Rebuild the :class:`Clip` of a clip table row (``checked``: of a :class:`CheckedRow`, decoded)."""
    if checked:
        with values_checked():
            return row_to_clip(row)
    meta = json.loads(row["meta_json"]) if row.get("meta_json") else {}
    for k in ("category", "category_inferred", "category_source", "split"):
        if row.get(k) is not None:
            meta[k] = row[k]
    if row.get("source_frames") is not None:
        meta["source_frames"] = decode_array(row, "source_frames").copy()
    prov = Provenance(
        row["source_path"], row["sha256"], row["source_format"], row.get("licence"), row.get("source_fps")
    )
    motion = Motion(row["fps"], decode_array(row, "rotations"), decode_array(row, "offsets"))
    return Clip(
        row["clip_id"],
        row["asset_id"],
        row["clip_name"],
        _skeleton_from(row),
        motion,
        prov,
        decode_array(row, "joint_skin_weight"),
        meta,
    )


def asset_to_row(asset: Asset) -> dict[str, Any]:
    """The asset table row of ``asset``."""
    m, sk, p = asset.mesh, asset.skin, asset.provenance
    n = 0 if m is None else len(m.vertices)
    k = 0 if sk is None else sk.joints.shape[1]
    empty3 = np.zeros((0, 3), np.float32)
    return {
        "asset_id": asset.asset_id,
        "source_path": p.source_path,
        "source_format": p.source_format,
        "sha256": p.sha256,
        "licence": p.licence,
        **_skeleton_columns(asset.skeleton),
        "num_vertices": n,
        "num_faces": 0 if m is None else len(m.faces),
        "vertices": _blob(empty3 if m is None else m.vertices, "float32"),
        "faces": _blob(np.zeros((0, 3), np.int32) if m is None else m.faces, "int32"),
        "uvs": None if m is None or m.uvs is None else _blob(m.uvs, "float32"),
        "skin_influences": k,
        "skin_joints": _blob(np.zeros((n, 0), np.int32) if sk is None else sk.joints, "int32"),
        "skin_weights": _blob(np.zeros((n, 0), np.float32) if sk is None else sk.weights, "float32"),
        "joint_skin_weight": _blob(asset.joint_skin_weight, "float32"),
        "textures": [
            {"name": t.name, "uri": t.uri, "mime": t.mime, "data": t.data} for t in (() if m is None else m.textures)
        ],
        "meta_json": json.dumps(asset.meta, sort_keys=True, default=_json_default) if asset.meta else None,
    }


def row_to_asset(row: dict[str, Any]) -> Asset:
    """Rebuild the :class:`Asset` of an asset table row."""
    prov = Provenance(row["source_path"], row["sha256"], row["source_format"], row.get("licence"))
    skel = _skeleton_from(row)
    mesh = skin = None
    if row["num_vertices"] > 0:
        tex = tuple(
            TextureRef(t.get("uri"), t.get("data"), t.get("mime"), t.get("name")) for t in row["textures"] or []
        )
        mesh = Mesh(decode_array(row, "vertices"), decode_array(row, "faces"), decode_array(row, "uvs"), tex)
        if row["skin_influences"] > 0:
            skin = Skin(decode_array(row, "skin_joints"), decode_array(row, "skin_weights"), skel.num_joints)
    meta = json.loads(row["meta_json"]) if row.get("meta_json") else {}
    return Asset(row["asset_id"], skel, prov, mesh, skin, meta)

"""The surface of a glTF skin: merged primitives, skin weights from every JOINTS_n/WEIGHTS_n set, textures."""

from __future__ import annotations

import re

import numpy as np

from ..data import Mesh, Skin, TextureRef
from .base import IngestError
from .gltf_io import Document, index

_SET = re.compile(r"^(JOINTS|WEIGHTS)_(\d+)$")
#: primitive modes: 0 points, 1 lines, 2 line loop, 3 line strip, 4 triangles, 5 triangle strip, 6 triangle fan
TRIANGLES, STRIP, FAN = 4, 5, 6


def triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """``(F, 3)`` triangles from a primitive's index list, strips and fans unrolled (degenerate ones dropped)."""
    idx = np.asarray(idx, dtype=np.int64)
    if mode == TRIANGLES:
        return idx[: len(idx) // 3 * 3].reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), np.int64)
    i = np.arange(len(idx) - 2)
    if mode == STRIP:
        even = i % 2 == 0  # odd triangles swap their first two corners to keep the winding
        f = np.stack([np.where(even, idx[i], idx[i + 1]), np.where(even, idx[i + 1], idx[i]), idx[i + 2]], axis=-1)
    else:
        f = np.stack([np.full_like(i, idx[0]), idx[i + 1], idx[i + 2]], axis=-1)
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return f[keep]


def _attributes(prim: dict) -> dict[str, int]:
    return {k: v for k, v in (prim.get("attributes") or {}).items() if v is not None}


def _material_textures(doc: Document, material: int | None, seen: set[int]) -> list[TextureRef]:
    """Images a material uses (base colour first), each image once per asset."""
    mats = doc.items("materials")
    if material is None:
        return []
    m = mats[index(material, len(mats), "material", doc.path)]
    infos = []
    pbr = m.get("pbrMetallicRoughness")
    if pbr is not None:
        infos += [pbr.get("baseColorTexture"), pbr.get("metallicRoughnessTexture")]
    infos += [m.get("normalTexture"), m.get("occlusionTexture"), m.get("emissiveTexture")]
    out = []
    textures = doc.items("textures")
    for info in infos:
        if info is None or info.get("index") is None:
            continue
        tex = textures[index(info["index"], len(textures), "texture", doc.path)]
        source = tex.get("source")
        if source is None or source in seen:
            continue
        seen.add(source)
        uri, data, mime = doc.image_bytes(source)
        if uri is None and data is None:
            continue
        name = doc.items("images")[source].get("name") or None
        out.append(TextureRef(uri=uri, data=data, mime=mime, name=name))
    return out


def skin_surface(
    doc: Document, skin_index: int, joint_map: np.ndarray, num_joints: int, to_model: np.ndarray
) -> tuple[Mesh | None, Skin | None, list[str]]:
    """Mesh and skin of every primitive of every mesh node bound to skin ``skin_index``.

    Args:
        joint_map: ``(len(skin.joints),)`` skeleton joint of each skin joint (JOINTS_n values index the skin).
        num_joints: J of the skeleton.
        to_model: ``(4, 4)`` matrix taking bind-space vertices to the model space of the rest skeleton.

    Returns:
        ``(mesh, skin, warnings)``; ``(None, None, ...)`` when no primitive has positions.
    """
    warnings: list[str] = []
    meshes = doc.items("meshes")
    lim = doc.limits
    verts, faces, uvs, joints, weights, textures = [], [], [], [], [], []
    seen_images: set[int] = set()
    total_v = total_f = 0
    for n_i, node in enumerate(doc.items("nodes")):
        if node.get("skin") != skin_index or node.get("mesh") is None:
            continue
        mesh = meshes[index(node["mesh"], len(meshes), f"node {n_i} mesh", doc.path)]
        for p_i, prim in enumerate(mesh.get("primitives") or []):
            what = f"mesh {node['mesh']} primitive {p_i}"
            attrs = _attributes(prim)
            if "POSITION" not in attrs:
                warnings.append(f"{what} has no POSITION; skipped")
                continue
            pos = doc.accessor(attrs["POSITION"])
            if pos.shape[1] != 3:
                raise IngestError("parse_error", f"{what} POSITION is not VEC3", doc.path)
            nv = len(pos)
            total_v += nv
            lim.check("vertices", total_v, doc.path)
            mode = prim.get("mode", TRIANGLES)
            idx = np.arange(nv) if prim.get("indices") is None else doc.accessor(prim["indices"])[:, 0]
            if len(idx) and (idx.min() < 0 or idx.max() >= nv):
                raise IngestError("bad_reference", f"{what} indexes vertex {int(idx.max())} of {nv}", doc.path)
            if mode in (TRIANGLES, STRIP, FAN):
                f = triangles(idx, mode)
            else:
                warnings.append(f"{what} has mode {mode} (points or lines): vertices kept, no faces")
                f = np.zeros((0, 3), np.int64)
            total_f += len(f)
            lim.check("faces", total_f, doc.path)
            if prim.get("targets"):
                warnings.append(f"{what} has {len(prim['targets'])} morph targets; ignored")
            base = sum(len(v) for v in verts)
            verts.append(pos)
            faces.append(f + base)
            uvs.append(doc.accessor(attrs["TEXCOORD_0"])[:, :2] if "TEXCOORD_0" in attrs else None)
            sets = sorted({int(m.group(2)) for k in attrs if (m := _SET.match(k))})
            pj, pw = [], []
            for s in sets:
                if f"JOINTS_{s}" not in attrs or f"WEIGHTS_{s}" not in attrs:
                    warnings.append(f"{what} has JOINTS_{s} or WEIGHTS_{s} without its pair; set skipped")
                    continue
                j = doc.accessor(attrs[f"JOINTS_{s}"])
                w = doc.accessor(attrs[f"WEIGHTS_{s}"])
                if j.shape != (nv, 4) or w.shape != (nv, 4):
                    raise IngestError("bad_skin", f"{what} JOINTS_{s}/WEIGHTS_{s} are not VEC4 per vertex", doc.path)
                if w.dtype.kind in "iu":  # integer weights must be normalised; treat them so even if unflagged
                    w = w / np.iinfo(w.dtype).max
                pj.append(j.astype(np.int64))
                pw.append(w.astype(np.float64))
            joints.append(np.concatenate(pj, axis=1) if pj else np.zeros((nv, 0), np.int64))
            weights.append(np.concatenate(pw, axis=1) if pw else np.zeros((nv, 0)))
            textures += _material_textures(doc, prim.get("material"), seen_images)
    if not verts:
        return None, None, warnings
    v = np.concatenate(verts).astype(np.float64)
    v = v @ to_model[:3, :3].T + to_model[:3, 3]
    if not np.all(np.isfinite(v)):
        raise IngestError("non_finite", "vertex positions hold NaN or infinite values", doc.path)
    uv = None
    if any(u is not None for u in uvs):
        if any(u is None for u in uvs):
            warnings.append("some primitives have no TEXCOORD_0; their uvs are zero")
        uv = np.concatenate([np.zeros((len(p), 2)) if u is None else u for p, u in zip(verts, uvs, strict=True)])
    k = max(j.shape[1] for j in joints)
    jj = np.concatenate([np.pad(j, ((0, 0), (0, k - j.shape[1]))) for j in joints])
    ww = np.concatenate([np.pad(w, ((0, 0), (0, k - w.shape[1]))) for w in weights])
    if k == 0:
        warnings.append("skinned mesh has no JOINTS_n/WEIGHTS_n; no skin weights")
        return Mesh(v, np.concatenate(faces), uv, tuple(textures)), None, warnings
    if not np.all(np.isfinite(ww)) or np.any(ww < 0):
        raise IngestError("bad_skin", "skin weights are negative or not finite", doc.path)
    used = ww > 0
    if np.any(used & (jj >= len(joint_map))):
        raise IngestError(
            "bad_skin", f"JOINTS_n names joint {int(jj[used].max())} of a {len(joint_map)}-joint skin", doc.path
        )
    jj = np.where(used, joint_map[np.clip(jj, 0, len(joint_map) - 1)], 0)
    unweighted = int((ww.sum(1) <= 0).sum())
    if unweighted:
        warnings.append(f"{unweighted} vertices have no skin weight")
    mesh = Mesh(v, np.concatenate(faces), uv, tuple(textures))
    return mesh, Skin(jj, ww, num_joints), warnings

"""Collada geometry and skin controllers: triangle meshes, texture coordinates, bind matrices and weights.

Collada skinning places a vertex ``v`` at ``Σ_j w_j · W_j · IBM_j · BSM · v`` (``W_j`` the joint's world matrix,
``IBM_j`` its inverse bind matrix, ``BSM`` the bind shape matrix). The reader's mesh is ``BSM · v`` and each
skinned joint's rest frame is ``IBM_j⁻¹``, so our ``G*_j · G_j⁻¹`` skinning reproduces that formula.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from .base import IngestError
from .collada_xml import Document, finite, floats, ints

PRIMITIVES = ("triangles", "polylist", "polygons", "trifans", "tristrips")
#: influences kept per vertex (the heaviest); more are dropped with a warning
MAX_INFLUENCES = 16


@dataclass
class Geometry:
    """A mesh in file coordinates: ``positions (P, 3)``, ``faces (F, 3)``, optional per-vertex ``uvs (P, 2)``."""

    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None


@dataclass
class SkinData:
    """One ``<skin>``: its geometry, ``bind_shape (4, 4)``, joint names, ``ibm (J, 4, 4)``, ``(N, K)`` influences.

    ``by_idref`` tells whether the joint names are node ids (IDREF_array) rather than sids (Name_array).
    """

    geometry: Geometry
    bind_shape: np.ndarray
    joint_names: list[str]
    by_idref: bool
    ibm: np.ndarray
    joints: np.ndarray
    weights: np.ndarray


def _inputs(prim: ET.Element) -> tuple[dict[str, tuple[ET.Element, int]], int]:
    """``semantic -> (input, offset)`` (the first TEXCOORD set only) and the index stride of a primitive."""
    found: dict[str, tuple[ET.Element, int]] = {}
    stride = 0
    for inp in prim.findall("input"):
        off = int(inp.get("offset", "0"))
        stride = max(stride, off + 1)
        found.setdefault(inp.get("semantic", ""), (inp, off))
    return found, stride


def _fans(rows: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Fan triangles ``(F, 3, stride)`` of consecutive polygons: ``counts`` corners each, in ``rows``."""
    n_tri = np.maximum(counts - 2, 0)
    poly = np.repeat(np.arange(len(counts)), n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    start = (np.cumsum(counts) - counts)[poly]
    return rows[np.stack([start, start + k + 1, start + k + 2], axis=1)]


def _strip(rows: np.ndarray) -> np.ndarray:
    """Triangles of one strip, every other one flipped to keep the winding."""
    k = np.arange(max(len(rows) - 2, 0))
    a, b = np.where(k % 2 == 0, k, k + 1), np.where(k % 2 == 0, k + 1, k)
    return rows[np.stack([a, b, k + 2], axis=1)]


def _triangles(doc: Document, prim: ET.Element, stride: int, what: str) -> np.ndarray:
    """Index rows ``(F, 3, stride)`` of the triangles of a primitive (polygons as fans, strips alternating)."""
    tag = prim.tag
    if tag in ("triangles", "polylist"):
        p = ints(prim.findtext("p"), f"{what} <p>", doc.path)
        if tag == "triangles":
            counts = np.full(len(p) // (3 * stride), 3)
        else:
            counts = ints(prim.findtext("vcount"), f"{what} <vcount>", doc.path)
            if np.any(counts < 0):
                raise IngestError("parse_error", f"{what}: negative vertex count", doc.path)
        if counts.sum() * stride != len(p):
            raise IngestError(
                "parse_error", f"{what}: <p> has {len(p)} indices, expected {counts.sum() * stride}", doc.path
            )
        rows = [p.reshape(-1, stride)]
    else:
        if prim.find("ph") is not None:
            doc.warnings.append(f"{what}: polygons with holes (<ph>) keep only their outer ring")
        rows = []
        for el in prim.findall("p") + [ph.find("p") for ph in prim.findall("ph") if ph.find("p") is not None]:
            p = ints(el.text, f"{what} <p>", doc.path)
            if len(p) % stride:
                raise IngestError(
                    "parse_error", f"{what}: a <p> has {len(p)} indices, not a multiple of {stride}", doc.path
                )
            rows.append(p.reshape(-1, stride))
        counts = np.array([len(r) for r in rows], dtype=np.int64)
    if counts.sum() > 3 * doc.limits.max_faces:
        raise IngestError("too_large", f"{what}: {counts.sum()} corners exceed the face limit", doc.path)
    if not rows:
        return np.zeros((0, 3, stride), dtype=np.int64)
    if tag == "tristrips":
        return np.concatenate([_strip(r) for r in rows])
    return _fans(np.concatenate(rows), counts)


def read_geometry(doc: Document, geom: ET.Element) -> Geometry:
    """The triangle mesh of a ``<geometry>`` (its ``<mesh>``), every primitive merged over the shared positions."""
    what = f"geometry {geom.get('id')!r}"
    mesh = geom.find("mesh")
    if mesh is None:
        raise IngestError("no_mesh", f"{what} has no <mesh> (splines and convex meshes are not read)", doc.path)
    verts = mesh.find("vertices")
    if verts is None:
        raise IngestError("parse_error", f"{what} has no <vertices>", doc.path)
    vin = {i.get("semantic"): i for i in verts.findall("input")}
    if "POSITION" not in vin:
        raise IngestError("parse_error", f"{what}: <vertices> has no POSITION input", doc.path)
    pos = np.asarray(doc.input_source(vin["POSITION"], what), dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] < 3:
        raise IngestError("parse_error", f"{what}: positions are not 3-vectors", doc.path)
    pos = finite(pos[:, :3], f"{what} positions", doc.path)
    doc.limits.check("vertices", len(pos), doc.path, what)
    tris, uv_rows, uv_src = [], [], None
    for prim in mesh:
        if prim.tag not in PRIMITIVES:
            continue
        found, stride = _inputs(prim)
        if "VERTEX" not in found:
            raise IngestError("parse_error", f"{what} <{prim.tag}> has no VERTEX input", doc.path)
        t = _triangles(doc, prim, stride, f"{what} <{prim.tag}>")
        tris.append(t[:, :, found["VERTEX"][1]])
        if "TEXCOORD" in found:
            src = doc.input_source(found["TEXCOORD"][0], what)
            if uv_src is None or src is uv_src:
                uv_src = src
                uv_rows.append((t[:, :, found["VERTEX"][1]], t[:, :, found["TEXCOORD"][1]]))
    faces = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    doc.limits.check("faces", len(faces), doc.path, what)
    if faces.size and (faces.min() < 0 or faces.max() >= len(pos)):
        raise IngestError("bad_reference", f"{what}: a face names a vertex outside [0, {len(pos)})", doc.path)
    uvs = _vertex_uvs(doc, what, len(pos), uv_src, uv_rows) if "TEXCOORD" not in vin else None
    if "TEXCOORD" in vin:
        uv = np.asarray(doc.input_source(vin["TEXCOORD"], what), dtype=np.float64)
        uvs = uv[:, :2] if uv.shape[0] == len(pos) and uv.shape[1] >= 2 else None
    return Geometry(pos, faces.astype(np.int64), uvs)


def _vertex_uvs(doc: Document, what: str, n: int, src, rows) -> np.ndarray | None:
    """Per-vertex UVs from per-corner ones: the first corner's where corners disagree (seams), with a warning."""
    if src is None or not rows:
        return None
    src = np.asarray(src, dtype=np.float64)
    v = np.concatenate([r[0].ravel() for r in rows])
    u = np.concatenate([r[1].ravel() for r in rows])
    if src.ndim != 2 or src.shape[1] < 2 or (u.size and (u.min() < 0 or u.max() >= len(src))):
        raise IngestError("bad_reference", f"{what}: texture coordinate indices out of range", doc.path)
    corner_uv = finite(src[u, :2], f"{what} texture coordinates", doc.path)
    uvs = np.zeros((n, 2))
    first = np.full(n, -1)
    order = np.arange(len(v))[::-1]
    first[v[order]] = order  # the smallest corner index per vertex wins
    has = first >= 0
    uvs[has] = corner_uv[first[has]]
    conflict = np.abs(corner_uv - uvs[v]).max(axis=1) > 1e-6 if len(v) else np.zeros(0, bool)
    if np.any(conflict):
        bad = len(np.unique(v[conflict]))
        doc.warnings.append(
            f"{what}: {bad} vertices have different UVs on different corners (seams); each keeps its first corner's"
        )
    return uvs


def _matrices(a, n: int, what: str, doc: Document) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape != (n, 16):
        raise IngestError("bad_skin", f"{what}: expected {n} 4x4 matrices, got {a.shape}", doc.path)
    return finite(a, what, doc.path).reshape(n, 4, 4)


def read_skin(doc: Document, controller: ET.Element) -> SkinData:
    """The ``<skin>`` of a controller, its weights as ``(N, K)`` arrays over the geometry's positions."""
    what = f"controller {controller.get('id')!r}"
    skin = controller.find("skin")
    if skin is None:
        raise IngestError("bad_skin", f"{what} has no <skin>", doc.path)
    src = doc.ref(skin.get("source"), f"{what} skin source", ("geometry", "controller"))
    if src.tag == "controller":
        morph = src.find("morph")
        if morph is None:
            raise IngestError("bad_skin", f"{what}: skin source is a controller without a <morph>", doc.path)
        doc.warnings.append(f"{what}: morph targets are ignored; the base mesh is skinned")
        src = doc.ref(morph.get("source"), f"{what} morph source", "geometry")
    geometry = read_geometry(doc, src)
    bsm_el = skin.find("bind_shape_matrix")
    bsm = np.eye(4) if bsm_el is None else floats(bsm_el.text, f"{what} bind_shape_matrix", doc.path, 16)
    bsm = finite(np.asarray(bsm).reshape(4, 4), f"{what} bind_shape_matrix", doc.path)
    jin = {i.get("semantic"): i for i in skin.findall("joints/input")}
    if "JOINT" not in jin or "INV_BIND_MATRIX" not in jin:
        raise IngestError("bad_skin", f"{what}: <joints> needs JOINT and INV_BIND_MATRIX inputs", doc.path)
    names = doc.input_source(jin["JOINT"], what)
    if not isinstance(names, list) or not names:
        raise IngestError("bad_skin", f"{what}: the JOINT source is not a non-empty name list", doc.path)
    doc.limits.check("joints", len(names), doc.path, what)
    by_idref = doc.ref(jin["JOINT"].get("source"), what).find("IDREF_array") is not None
    ibm = _matrices(doc.input_source(jin["INV_BIND_MATRIX"], what), len(names), f"{what} inverse bind matrices", doc)
    if np.any(np.abs(np.linalg.det(ibm[:, :3, :3])) < 1e-12):
        raise IngestError("bad_skin", f"{what}: a singular inverse bind matrix", doc.path)
    joints, weights = _weights(doc, skin, len(names), len(geometry.positions), what)
    return SkinData(geometry, bsm, names, by_idref, ibm, joints, weights)


def _weights(doc: Document, skin: ET.Element, num_joints: int, num_verts: int, what: str):
    vw = skin.find("vertex_weights")
    if vw is None:
        raise IngestError("bad_skin", f"{what} has no <vertex_weights>", doc.path)
    found, stride = _inputs(vw)
    if "JOINT" not in found or "WEIGHT" not in found:
        raise IngestError("bad_skin", f"{what}: <vertex_weights> needs JOINT and WEIGHT inputs", doc.path)
    w_src = np.asarray(doc.input_source(found["WEIGHT"][0], what), dtype=np.float64)
    w_src = finite(w_src[:, 0] if w_src.ndim == 2 else w_src.ravel(), f"{what} weights", doc.path)
    vcount = ints(vw.findtext("vcount"), f"{what} <vcount>", doc.path)
    v = ints(vw.findtext("v"), f"{what} <v>", doc.path)
    if len(vcount) != num_verts:
        raise IngestError(
            "bad_skin", f"{what}: weights for {len(vcount)} vertices, the mesh has {num_verts}", doc.path
        )
    if np.any(vcount < 0) or vcount.sum() * stride != len(v):
        raise IngestError(
            "bad_skin", f"{what}: <v> has {len(v)} indices, <vcount> needs {vcount.sum() * stride}", doc.path
        )
    v = v.reshape(-1, stride)
    j, wi = v[:, found["JOINT"][1]], v[:, found["WEIGHT"][1]]
    if len(j) and (j.max() >= num_joints or j.min() < -1 or wi.min() < 0 or wi.max() >= len(w_src)):
        raise IngestError("bad_skin", f"{what}: a joint or weight index is out of range", doc.path)
    w = w_src[wi] if len(wi) else np.zeros(0)
    if np.any(j == -1):
        doc.warnings.append(f"{what}: influences of the bind shape itself (joint -1) are dropped")
        w = np.where(j == -1, 0.0, w)
    rows = np.repeat(np.arange(num_verts), vcount)
    order = np.lexsort((-w, rows))  # per vertex, heaviest influence first
    rows, j, w = rows[order], j[order], w[order]
    cols = np.arange(len(j)) - np.repeat(np.cumsum(vcount) - vcount, vcount)
    if len(vcount) and vcount.max() > MAX_INFLUENCES:
        doc.warnings.append(
            f"{what}: up to {int(vcount.max())} influences per vertex; the {MAX_INFLUENCES} heaviest kept"
        )
        keep = cols < MAX_INFLUENCES
        rows, cols, j, w = rows[keep], cols[keep], j[keep], w[keep]
    k = int(min(max(vcount.max(), 1), MAX_INFLUENCES)) if len(vcount) else 1
    joints, weights = np.zeros((num_verts, k), np.int64), np.zeros((num_verts, k))
    joints[rows, cols], weights[rows, cols] = np.maximum(j, 0), w
    return joints, weights

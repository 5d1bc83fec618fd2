"""The glTF node graph read into a :class:`~mobjaverse.readers.scene.Hierarchy`, and a scene's members.

glTF nodes hold a local transform (``matrix`` or TRS, column-major, quaternions ``(x, y, z, w)``). The
hierarchy is checked before it is used: every child index in range, no node with two parents, no cycle.
Everything after that (world matrices, rigs, rest poses) is format-neutral: :mod:`mobjaverse.readers.scene`.
"""

from __future__ import annotations

import numpy as np

from .. import quat
from .base import IngestError
from .gltf_io import Document, index
from .scene import Hierarchy, validated_depths


def _floats(value, n: int, what: str, doc: Document) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise IngestError("parse_error", f"{what} is not a list of numbers", doc.path) from e
    if a.shape != (n,):
        raise IngestError("parse_error", f"{what} has {a.size} values, expected {n}", doc.path)
    if not np.all(np.isfinite(a)):
        raise IngestError("non_finite", f"{what} holds NaN or infinite values", doc.path)
    return a


def build_hierarchy(doc: Document) -> Hierarchy:
    """Validate the node graph of ``doc`` and read every node's default transform."""
    nodes = doc.items("nodes")
    n = len(nodes)
    parents = np.full(n, -1, dtype=np.int64)
    for i, node in enumerate(nodes):
        for c in node.get("children") or []:
            c = index(c, n, f"node {i} child", doc.path)
            if c == i:
                raise IngestError("cyclic_hierarchy", f"node {i} is its own child", doc.path)
            if parents[c] >= 0:
                raise IngestError("multiple_parents", f"node {c} has two parents ({parents[c]} and {i})", doc.path)
            parents[c] = i
    depth = validated_depths(parents, doc.path)
    # batched: matrix nodes decomposed in one call, TRS nodes composed in one call
    t_all, q_all, s_all = np.zeros((n, 3)), np.tile([1.0, 0, 0, 0], (n, 1)), np.ones((n, 3))
    local = np.empty((n, 4, 4))
    is_matrix = np.zeros(n, bool)
    for i, node in enumerate(nodes):
        if node.get("matrix") is not None:
            local[i] = _floats(node["matrix"], 16, f"node {i} matrix", doc).reshape(4, 4).T  # column-major
            is_matrix[i] = True
            continue
        t, q, sc = (node.get(k) for k in ("translation", "rotation", "scale"))
        if t is not None:
            t_all[i] = _floats(t, 3, f"node {i} translation", doc)
        if q is not None:
            q_all[i] = quat.from_xyzw(_floats(q, 4, f"node {i} rotation", doc))
        if sc is not None:
            s_all[i] = _floats(sc, 3, f"node {i} scale", doc)
    if is_matrix.any():
        t_all[is_matrix], q_all[is_matrix], s_all[is_matrix] = quat.decompose_matrix(local[is_matrix])
    trs_nodes = ~is_matrix
    q_all[trs_nodes] = quat.normalize(q_all[trs_nodes])
    local[trs_nodes] = quat.compose_matrix(t_all[trs_nodes], q_all[trs_nodes], s_all[trs_nodes])
    trs = list(zip(t_all, q_all, s_all, strict=True))
    names = [nd.get("name") for nd in nodes]
    names = [nm if isinstance(nm, str) and nm else f"node{i}" for i, nm in enumerate(names)]
    return Hierarchy(parents, depth, trs, local, names)


def scene_members(doc: Document, h: Hierarchy) -> list[int]:
    """Every node of the default scene (all top-level nodes when the file has no scene)."""
    scenes = doc.items("scenes")
    if scenes:
        s = doc.json.get("scene", 0)
        tops = [
            index(t, len(h.parents), "scene node", doc.path)
            for t in scenes[index(s, len(scenes), "scene", doc.path)].get("nodes") or []
        ]
    else:
        tops = [i for i in range(len(h.parents)) if h.parents[i] < 0]
    if not tops:
        raise IngestError("no_skeleton", "the scene has no nodes", doc.path)
    tops = [t for t in tops if h.parents[t] < 0] or tops
    members, stack = [], list(reversed(tops))
    nodes = doc.items("nodes")
    while stack:
        n = stack.pop()
        members.append(n)
        stack.extend(reversed([int(c) for c in nodes[n].get("children") or []]))
    return members

"""The glTF node graph: validated hierarchy, local and world matrices, and the joint tree of a rig.

glTF nodes hold a local transform (``matrix`` or TRS, column-major, quaternions ``(x, y, z, w)``); a node's
world matrix is the product of the local matrices up its parent chain. The hierarchy is checked before it
is used: every child index in range, no node with two parents, no cycle. A rig is a set of nodes made into a
:class:`~mobjaverse.data.Skeleton`: each joint's parent is its nearest ancestor in the set, and a set that is a
forest is rooted at the nearest common ancestor node (or a synthetic identity root when there is none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import quat
from .base import IngestError
from .gltf_io import Document, index

#: skeleton entry of a synthetic root (not a glTF node; identity transform at the origin)
SYNTHETIC = -1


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


@dataclass
class Hierarchy:
    """The validated node graph.

    Attributes:
        parents: ``(N,)`` parent node of each node, -1 for top-level nodes.
        depth: ``(N,)`` depth of each node (top-level nodes 0).
        trs: per node the default ``(t (3,), q (4,) w-first, s (3,))``; a ``matrix`` node is decomposed here.
        local: ``(N, 4, 4)`` default local matrices (a ``matrix`` node keeps its exact matrix).
        names: node names (``node<k>`` where absent).
    """

    parents: np.ndarray
    depth: np.ndarray
    trs: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    local: np.ndarray
    names: list[str]

    def ancestors(self, n: int) -> list[int]:
        """Ancestors of node ``n``, nearest first."""
        out = []
        p = self.parents[n]
        while p >= 0:
            out.append(int(p))
            p = self.parents[p]
        return out

    def closure(self, nodes) -> list[int]:
        """``nodes`` and all their ancestors, parents before children."""
        keep = set()
        for n in nodes:
            if n == SYNTHETIC or n in keep:
                continue
            keep.add(n)
            keep.update(self.ancestors(n))
        return sorted(keep, key=lambda n: (self.depth[n], n))

    def world(self, nodes, animated: dict[int, np.ndarray] | None = None) -> dict[int, np.ndarray]:
        """World matrices of ``nodes`` (and their ancestors): ``(4, 4)`` where static, ``(T, 4, 4)`` where animated.

        Args:
            animated: node -> ``(T, 4, 4)`` local matrices that replace the default ones.
        """
        animated = animated or {}
        out: dict[int, np.ndarray] = {}
        for n in self.closure(nodes):
            local = animated.get(n, self.local[n])
            p = self.parents[n]
            out[n] = local if p < 0 else out[int(p)] @ local
        return out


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
    depth = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        chain, p = [], i
        while p >= 0 and depth[p] < 0:
            chain.append(p)
            if len(chain) > n:
                raise IngestError("cyclic_hierarchy", f"node {i} is its own ancestor", doc.path)
            p = parents[p]
        base = -1 if p < 0 else depth[p]
        for k, c in enumerate(reversed(chain)):
            depth[c] = base + 1 + k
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


@dataclass
class Rig:
    """A set of nodes arranged as a skeleton.

    Attributes:
        nodes: the node of each joint, topologically sorted; :data:`SYNTHETIC` for an added root.
        parents: ``(J,)`` skeleton parent array.
        names: joint names.
        added_root: whether the root was added (a common ancestor outside the set, or synthetic).
    """

    nodes: list[int]
    parents: np.ndarray
    names: tuple[str, ...]
    added_root: bool

    def joint_of(self) -> dict[int, int]:
        return {n: j for j, n in enumerate(self.nodes)}


def make_rig(h: Hierarchy, members: list[int], path) -> Rig:
    """Arrange ``members`` (node indices, in their source order) as one rooted, topologically sorted tree."""
    if len(set(members)) != len(members):
        raise IngestError("bad_skin", "a node is listed twice as a joint", path)
    inset = set(members)

    def nearest(n: int) -> int:
        return next((a for a in h.ancestors(n) if a in inset), SYNTHETIC)

    parent_of = {n: nearest(n) for n in members}
    roots = [n for n in members if parent_of[n] == SYNTHETIC]
    added = False
    order_key = {n: k for k, n in enumerate(members)}
    if len(roots) > 1:
        common = set(h.ancestors(roots[0]))
        for r in roots[1:]:
            common &= set(h.ancestors(r))
        root = max(common, key=lambda a: h.depth[a]) if common else SYNTHETIC
        added = True
        for r in roots:
            parent_of[r] = root
        parent_of[root] = None
        order_key[root] = -1
    else:
        root = roots[0]
        parent_of[root] = None
    # keep the source order when it is already parent-first; otherwise a depth-first order from the root
    order = [root] + [n for n in members if n != root]
    pos = {n: j for j, n in enumerate(order)}
    if any(parent_of[n] is not None and pos[parent_of[n]] > pos[n] for n in order):
        children: dict[int, list[int]] = {n: [] for n in parent_of}
        for n, p in parent_of.items():
            if p is not None:
                children[p].append(n)
        order, stack = [], [root]
        while stack:
            n = stack.pop()
            order.append(n)
            stack.extend(sorted(children[n], key=order_key.__getitem__, reverse=True))
        pos = {n: j for j, n in enumerate(order)}
    parents = np.array([-1 if parent_of[n] is None else pos[parent_of[n]] for n in order], dtype=np.int32)
    names = tuple("root" if n == SYNTHETIC else h.names[n] for n in order)
    return Rig(order, parents, names, added)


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


def rest_from_matrices(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest ``(m (J, 4), p (J, 3))`` from ``(J, 4, 4)`` global matrices, scale dropped from the rotations."""
    t, q, _ = quat.decompose_matrix(mats)
    return q, t

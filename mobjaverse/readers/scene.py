"""Format-neutral scene code every reader shares: node hierarchy, world matrices, rigs and rest poses.

A reader parses its format into a :class:`Hierarchy` (parent of each node, default local matrices and TRS,
names), already in our coordinates (docs/conventions.md); from there the steps are the same
for every format: choose the nodes that are joints, arrange them as a :class:`Rig` (:func:`make_rig`),
evaluate their world matrices, static or animated (:func:`rig_world`), take the rest pose from the rest
world matrices (:func:`rest_from_matrices`) and the motion from the posed ones
(:func:`mobjaverse.kinematics.inverse_matrices`).

A rig's joint set is any set of nodes: each joint's parent is its nearest ancestor in the set, and a set that
is a forest is rooted at the nearest common ancestor node (or a synthetic identity root, :data:`SYNTHETIC`,
when there is none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import quat
from .base import IngestError

#: skeleton entry of a synthetic root (not a node of the file; identity transform at the origin)
SYNTHETIC = -1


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
        """``nodes`` and all their ancestors, parents before children.

        Linear in the closure's size: each walk up stops at the first node already kept, so a deep chain
        above many joints is walked once, not once per joint.
        """
        keep: set[int] = set()
        for n in nodes:
            while n != SYNTHETIC and n >= 0 and n not in keep:
                keep.add(int(n))
                n = int(self.parents[n])
        return sorted(keep, key=lambda n: (self.depth[n], n))

    def nearest_in(self, nodes, inset: set[int]) -> dict[int, int]:
        """For each node of ``nodes``, its nearest proper ancestor in ``inset`` (:data:`SYNTHETIC` if none).

        One pass over the closure, parents first, instead of one walk to the top per node.
        """
        above: dict[int, int] = {}
        for n in self.closure(nodes):
            p = int(self.parents[n])
            above[n] = SYNTHETIC if p < 0 else (p if p in inset else above[p])
        return {n: above[n] for n in nodes}

    def common_ancestor(self, nodes) -> int:
        """The deepest node that is a proper ancestor of every node of ``nodes`` (:data:`SYNTHETIC` if none)."""

        def up(a: int) -> int:
            return int(self.parents[a])

        nodes = list(nodes)
        lca = up(nodes[0])
        for n in nodes[1:]:
            b = up(n)
            while lca >= 0 and b >= 0 and lca != b:
                if self.depth[lca] >= self.depth[b]:
                    lca = up(lca)
                else:
                    b = up(b)
            if lca < 0 or b < 0:
                return SYNTHETIC
        return lca if lca >= 0 else SYNTHETIC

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


def validated_depths(parents: np.ndarray, path) -> np.ndarray:
    """``(N,)`` depth of every node of a parent array (-1 for top-level nodes), cycles refused."""
    n = len(parents)
    depth = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        chain, p = [], i
        while p >= 0 and depth[p] < 0:
            chain.append(p)
            if len(chain) > n:
                raise IngestError("cyclic_hierarchy", f"node {i} is its own ancestor", path)
            p = parents[p]
        base = -1 if p < 0 else depth[p]
        for k, c in enumerate(reversed(chain)):
            depth[c] = base + 1 + k
    return depth


def rig_world(
    h: Hierarchy, rig: Rig, animated: dict[int, np.ndarray] | None = None, frames: int | None = None
) -> np.ndarray:
    """World matrices of the rig's joints: ``(J, 4, 4)`` static, or ``(T, J, 4, 4)`` with ``frames``.

    Args:
        animated: node -> ``(T, 4, 4)`` local matrices replacing the default ones (``frames`` must be T).
    """
    world = h.world([n for n in rig.nodes if n != SYNTHETIC], animated)
    shape = (len(rig.nodes), 4, 4) if frames is None else (frames, len(rig.nodes), 4, 4)
    out = np.broadcast_to(np.eye(4), shape).copy()
    for j, n in enumerate(rig.nodes):
        if n != SYNTHETIC:
            out[..., j, :, :] = world[n]
    return out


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
    parent_of = h.nearest_in(members, set(members))
    roots = [n for n in members if parent_of[n] == SYNTHETIC]
    added = False
    order_key = {n: k for k, n in enumerate(members)}
    if len(roots) > 1:
        root = h.common_ancestor(roots)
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


def rest_from_matrices(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest ``(m (J, 4), p (J, 3))`` from ``(J, 4, 4)`` global matrices, scale dropped from the rotations."""
    t, q, _ = quat.decompose_matrix(mats)
    return q, t

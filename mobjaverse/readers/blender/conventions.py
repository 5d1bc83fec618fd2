"""The native readers' skeleton conventions on the Blender path's rigs (main process).

The Blender path's world motion already equals the native readers'; what differs is how a skeleton is
written down: the joint order, each joint's body frame (its rest orientation, and with it every local
rotation), and for BVH the end sites. Here a rig is re-expressed in the native convention of its format,
so both engines give the same skeleton columns:

- **glTF**: joints in the native order (the skin's joint list, root first, parent-first, else depth-first
  in that order; all nodes in index order for object rigs), and the frames of *objects* (the armature
  object as a virtual root, every joint of an object rig, whose virtual root is the Blender world) put back
  in the glTF node frame: Blender's
  importer maps a node's rotation ``R`` to ``A R A^-1`` (``A``: Y up to Z up), which our axis map turns into
  ``R C``; a constant right factor ``C^T`` restores ``R``. Bones keep their frames (with the importer's
  default bone heuristic an edit bone carries the node's frame). Blender's object-rig root
  ``__scene_root__`` is the native ``root``.
- **BVH**: joints in the file's order, world-aligned rest frames (identity rest rotations, as the native
  reader writes), and the ``End Site`` leaves the native reader keeps (``<parent>_End``), placed at their
  offsets in their parent's frame (Blender makes them bone tails).

A constant right factor ``D`` on a joint's global orientations, ``q' = q D`` for the rest and every frame,
changes only the body frame: world positions are untouched, and local rotations change by constant
factors, so slerp between keys (``keys.py``) is unaffected.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ... import quat
from ...quat import Z_UP_TO_Y_UP
from .clip_rules import _gltf_json

#: right factor restoring a glTF node's frame from a Blender object's: ``C^T`` as a quaternion
OBJECT_TO_NODE = quat.conj(quat.from_matrix(Z_UP_TO_Y_UP))


@dataclass
class Convention:
    """New joint ``i`` is old joint ``perm[i]`` (``-1``: an added leaf), with frame factor ``right[i]``."""

    perm: np.ndarray
    names: tuple[str, ...]
    parents: np.ndarray
    right: np.ndarray
    #: added leaves: (new index, offset (3,) in the parent's frame, ours, metres)
    leaves: list[tuple[int, np.ndarray]] = field(default_factory=list)

    def apply(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(..., J_old, 3)`` and orientations ``(..., J_old, 4)`` -> the new joints'."""
        src = np.maximum(self.perm, 0)
        p2 = p[..., src, :].copy()
        q2 = quat.mul(q[..., src, :], np.broadcast_to(self.right, q[..., src, :].shape))
        for i, offset in self.leaves:
            parent = self.parents[i]
            q2[..., i, :] = q2[..., parent, :]
            along = quat.rotate(q2[..., parent, :], np.broadcast_to(offset, p2[..., i, :].shape))
            p2[..., i, :] = p2[..., parent, :] + along
        return p2, q2

    def old_to_new(self) -> np.ndarray:
        inv = np.full(int(self.perm.max()) + 1 if len(self.perm) else 0, -1, dtype=np.int64)
        for i, j in enumerate(self.perm):
            if j >= 0:
                inv[j] = i
        return inv


def native_order(parents: np.ndarray, key: list[float]) -> list[int]:
    """The native rig order: root first, then by ``key`` when that is parent-first, else depth-first by ``key``."""
    n = len(parents)
    roots = [j for j in range(n) if parents[j] < 0]
    root = roots[0]
    order = [root] + sorted((j for j in range(n) if j != root), key=lambda j: key[j])
    pos = {j: i for i, j in enumerate(order)}
    if all(parents[j] < 0 or pos[parents[j]] < pos[j] for j in order) and len(roots) == 1:
        return order
    children: dict[int, list[int]] = {j: [] for j in range(n)}
    for j in range(n):
        if parents[j] >= 0:
            children[int(parents[j])].append(j)
    order, stack = [], [root]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(sorted(children[j], key=lambda c: key[c], reverse=True))
    return order


def _reorder(order: list[int], parents: np.ndarray, names, right: np.ndarray) -> Convention:
    pos = {j: i for i, j in enumerate(order)}
    new_parents = np.array([-1 if parents[j] < 0 else pos[int(parents[j])] for j in order], dtype=np.int32)
    return Convention(np.array(order), tuple(names[j] for j in order), new_parents, right[order])


def gltf_convention(
    source, names: tuple[str, ...], parents: np.ndarray, kind: str, virtual: bool
) -> Convention | None:
    """The native glTF convention for one rig, or None when the file's tables do not match it."""
    try:
        doc = _gltf_json(source)
    except (OSError, ValueError):
        return None
    nodes = doc.get("nodes") or []
    node_names = [nd.get("name") or f"node{i}" for i, nd in enumerate(nodes)]
    index = {nm: i for i, nm in enumerate(node_names)}
    skins = doc.get("skins") or []
    if kind == "armature":
        if len(skins) != 1:
            return None
        member_key = {node_names[j]: k for k, j in enumerate(skins[0].get("joints") or []) if j < len(nodes)}
    else:
        member_key = {nm: i for nm, i in index.items()}
    key = [member_key.get(nm, -1) for nm in names]
    n = len(names)
    right = np.tile(quat.identity((1,), np.float64), (n, 1))
    if kind == "objects":  # every joint is an object, the virtual scene root the Blender world itself
        right[:] = OBJECT_TO_NODE
    elif virtual:
        right[0] = OBJECT_TO_NODE
    names = tuple("root" if (kind == "objects" and virtual and j == 0) else nm for j, nm in enumerate(names))
    return _reorder(native_order(parents, key), parents, names, right)


def bvh_convention(
    bvh, unique_names: tuple[str, ...], names: tuple[str, ...], parents: np.ndarray, rest_q: np.ndarray, scale: float
) -> Convention | None:
    """The native BVH convention: file order, identity rests, end sites as leaves (``bvh``: ``parse_bvh``'s)."""
    where = {nm: j for j, nm in enumerate(names)}
    perm, leaves, new_parents = [], [], []
    for k, jt in enumerate(bvh.joints):
        if jt.end_site:
            perm.append(-1)
            leaves.append((k, np.asarray(jt.offset, dtype=np.float64) * scale))
        elif unique_names[k] in where or jt.name in where:
            perm.append(where.get(unique_names[k], where.get(jt.name)))
        else:
            return None  # a joint Blender did not make (a synthetic root): keep Blender's skeleton
        new_parents.append(jt.parent)
    right = np.tile(quat.identity((1,), np.float64), (len(perm), 1))
    for i, j in enumerate(perm):
        if j >= 0:
            right[i] = quat.conj(rest_q[j])
    if sorted(j for j in perm if j >= 0) != list(range(len(names))):
        return None
    return Convention(np.array(perm), tuple(unique_names), np.array(new_parents, dtype=np.int32), right, leaves)

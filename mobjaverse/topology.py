"""Tree identity: ``topology_hash`` (shape of the rooted tree alone) and ``rig_hash`` (plus rest geometry).

``topology_hash`` is the AHU canonical form of the rooted tree: each node's code is ``(`` followed by
its children's codes sorted, then ``)``. Two skeletons share it exactly when their rooted trees are
isomorphic, whatever the joint order and names. ``rig_hash`` walks the tree in that canonical order
and adds the rest geometry quantised to a grid relative to the skeleton's size, to find duplicate rigs.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np


def children_lists(parents: np.ndarray) -> list[list[int]]:
    """Children of each joint, in index order."""
    kids: list[list[int]] = [[] for _ in range(len(parents))]
    for j, p in enumerate(np.asarray(parents).tolist()):
        if p >= 0:
            kids[p].append(j)
    return kids


def subtree_sums(parents: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``(J,)`` sum of ``values`` over each joint's subtree, itself included (parents topologically sorted);
    ``values`` of ones give the subtree sizes."""
    parents = np.asarray(parents)
    sub = np.array(values, dtype=np.result_type(np.asarray(values).dtype, np.int64))
    for j in range(len(parents) - 1, 0, -1):  # children after parents: accumulate upwards
        if parents[j] >= 0:
            sub[parents[j]] += sub[j]
    return sub


def _key(parents: np.ndarray) -> bytes:
    return np.asarray(parents, dtype=np.int64).tobytes()


@functools.lru_cache(maxsize=1024)  # a function of the parent array alone; datasets repeat few topologies
def _codes(key: bytes) -> tuple[str, ...]:
    parents = np.frombuffer(key, dtype=np.int64)
    kids = children_lists(parents)
    codes = [""] * len(parents)
    for j in range(len(parents) - 1, -1, -1):  # children have larger indices than parents
        codes[j] = "(" + "".join(sorted(codes[c] for c in kids[j])) + ")"
    return tuple(codes)


@functools.lru_cache(maxsize=1024)
def _order(key: bytes) -> tuple[int, ...]:
    parents = np.frombuffer(key, dtype=np.int64)
    codes = _codes(key)
    kids = children_lists(parents)
    order: list[int] = []
    stack = [0] if len(parents) else []
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(sorted(kids[j], key=lambda c: (codes[c], c), reverse=True))
    return tuple(order)


def canonical_codes(parents: np.ndarray) -> list[str]:
    """AHU code of the subtree under every joint (parents must be topologically sorted)."""
    return list(_codes(_key(parents)))


def canonical_order(parents: np.ndarray) -> list[int]:
    """A joint order that depends only on the tree's shape (pre-order, children by canonical code).

    Ties between isomorphic sibling subtrees are broken by index, which does not change the result
    of anything computed from the shape alone.
    """
    return list(_order(_key(parents)))


def topology_hash(parents: np.ndarray) -> str:
    """Hex digest (16 chars) of the rooted tree's canonical form."""
    code = _codes(_key(parents))[0] if len(parents) else ""
    return hashlib.sha256(code.encode()).hexdigest()[:16]


def rig_hash(parents: np.ndarray, rest_positions: np.ndarray, rest_rotations: np.ndarray, grid: float = 1e-3) -> str:
    """Topology plus rest geometry quantised to ``grid`` times the skeleton's bounding-box extent.

    Positions are taken relative to the root, so a rig moved in space keeps its hash. Quaternions are
    made canonical (``w >= 0``) before quantising.
    """
    parents = np.asarray(parents)
    pos = np.asarray(rest_positions, dtype=np.float64)
    rot = np.asarray(rest_rotations, dtype=np.float64)
    extent = float(np.ptp(pos, axis=0).max()) if len(pos) > 1 else 1.0
    extent = extent if extent > 0 else 1.0
    order = canonical_order(parents)
    rel = (pos - pos[0]) / extent
    rot = np.where(rot[:, :1] < 0, -rot, rot)
    qp = np.round(rel[order] / grid).astype(np.int64)
    qr = np.round(rot[order] / grid).astype(np.int64)
    h = hashlib.sha256(_codes(_key(parents))[0].encode())
    h.update(qp.tobytes())
    h.update(qr.tobytes())
    return h.hexdigest()[:16]


def joint_depths(parents: np.ndarray) -> np.ndarray:
    """Depth of each joint (root 0)."""
    parents = np.asarray(parents)
    d = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        d[j] = d[parents[j]] + 1
    return d

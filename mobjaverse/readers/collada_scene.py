"""The Collada node tree of the visual scene: transform stacks, ``<instance_node>`` expansion, world matrices.

A node's local matrix is the product, in document order, of its transform elements: ``matrix`` (16 values,
row-major), ``translate``, ``rotate`` (axis and angle in degrees), ``scale``, ``lookat`` and ``skew``. Each
element keeps its ``sid`` so animation channels can replace its values. ``<instance_node>`` instantiates
another node (and its subtree) as a child; an instance that reaches one of its own ancestors is a
``cyclic_hierarchy``. The result is a :class:`~mobjaverse.readers.scene.Hierarchy`, the node graph the
glTF reader uses too, so rigs are built the same way for both formats.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .. import quat
from .base import IngestError
from .collada_xml import Document, convert_frames, finite, floats
from .scene import Hierarchy

#: transform element -> number of values
TRANSFORMS = {"matrix": 16, "translate": 3, "rotate": 4, "scale": 3, "lookat": 9, "skew": 7}


@dataclass
class Op:
    """One transform element of a node: ``kind`` (a key of :data:`TRANSFORMS`), its ``sid`` and values."""

    kind: str
    sid: str | None
    values: np.ndarray


def op_matrices(kind: str, v: np.ndarray) -> np.ndarray:
    """``(T, 4, 4)`` matrices of one transform element from values ``(T, n)`` (file units and axes)."""
    t = len(v)
    out = np.broadcast_to(np.eye(4), (t, 4, 4)).copy()
    if kind == "matrix":
        return v.reshape(t, 4, 4).copy()
    if kind == "translate":
        out[:, :3, 3] = v
    elif kind == "scale":
        out[:, [0, 1, 2], [0, 1, 2]] = v
    elif kind == "rotate":
        axis = v[:, :3]
        norm = np.linalg.norm(axis, axis=-1, keepdims=True)
        axis = np.where(norm > 0, axis / np.where(norm > 0, norm, 1), [[1.0, 0, 0]])
        out[:, :3, :3] = quat.to_matrix(quat.from_axis_angle(axis, np.radians(v[:, 3])))
    elif kind == "lookat":
        eye, target, up = v[:, 0:3], v[:, 3:6], v[:, 6:9]
        z = eye - target
        z /= np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), 1e-12)
        x = np.cross(up, z)
        x /= np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
        out[:, :3, 0], out[:, :3, 1], out[:, :3, 2], out[:, :3, 3] = x, np.cross(z, x), z, eye
    return out  # skew is left as identity (warned when read)


@dataclass
class Node:
    """One node instance of the scene tree (an ``<instance_node>`` target appears once per instance)."""

    element: ET.Element
    parent: int
    ops: list[Op]
    id: str | None
    sid: str | None
    name: str
    is_joint: bool
    controllers: list[tuple[str, list[str]]] = field(default_factory=list)  # (controller url, skeleton urls)
    geometries: list[str] = field(default_factory=list)


def _ops(doc: Document, el: ET.Element, what: str) -> list[Op]:
    ops = []
    for c in el:
        n = TRANSFORMS.get(c.tag)
        if n is None:
            continue
        v = finite(floats(c.text, f"{what} <{c.tag}>", doc.path, n), f"{what} <{c.tag}>", doc.path)
        if c.tag == "skew":
            doc.warnings.append(f"{what}: <skew> is not supported and was ignored")
        ops.append(Op(c.tag, c.get("sid"), v))
    return ops


def scene_nodes(doc: Document) -> list[Node]:
    """Every node instance of the visual scene, parents before children (document order)."""
    inst = doc.root.find("scene/instance_visual_scene")
    if inst is not None:
        vs = doc.ref(inst.get("url"), "scene instance_visual_scene", "visual_scene")
    else:
        vs = doc.root.find("library_visual_scenes/visual_scene")
    if vs is None:
        raise IngestError("no_skeleton", "the file has no visual scene", doc.path)
    nodes: list[Node] = []
    # a depth-first walk; (element, parent index) enters a node, (element, None) leaves it. ``on_path`` holds
    # the elements from the scene root down to the current one (cycle detection in O(1), so deep nesting
    # stays linear)
    stack: list[tuple[ET.Element, int | None]] = [(c, -1) for c in reversed(vs.findall("node"))]
    on_path: set[int] = set()
    while stack:
        el, parent = stack.pop()
        if parent is None:
            on_path.discard(id(el))
            continue
        if id(el) in on_path:
            raise IngestError(
                "cyclic_hierarchy",
                f"node {el.get('id') or el.get('name')!r} instantiates itself through <instance_node>",
                doc.path,
            )
        if len(nodes) >= doc.limits.max_nodes:
            raise IngestError("too_large", f"more than {doc.limits.max_nodes} scene nodes", doc.path)
        name = el.get("name") or el.get("id") or el.get("sid") or f"node{len(nodes)}"
        node = Node(
            el,
            parent,
            _ops(doc, el, f"node {name!r}"),
            el.get("id"),
            el.get("sid"),
            name,
            el.get("type", "NODE").upper() == "JOINT",
        )
        for ic in el.findall("instance_controller"):
            node.controllers.append((ic.get("url", ""), [(s.text or "").strip() for s in ic.findall("skeleton")]))
        node.geometries = [g.get("url", "") for g in el.findall("instance_geometry")]
        me = len(nodes)
        nodes.append(node)
        children: list[ET.Element] = []
        for c in el:
            if c.tag == "node":
                children.append(c)
            elif c.tag == "instance_node":
                children.append(doc.ref(c.get("url"), f"node {name!r} instance_node", "node"))
        on_path.add(id(el))
        stack.append((el, None))
        stack.extend((c, me) for c in reversed(children))
    if not nodes:
        raise IngestError("no_skeleton", "the visual scene has no nodes", doc.path)
    return nodes


def local_matrix(ops: list[Op], frames: int | None = None, override: dict[int, np.ndarray] | None = None):
    """The product of a node's transform stack: ``(4, 4)``, or ``(T, 4, 4)`` with animated element values.

    Args:
        override: element index -> ``(T, n)`` values replacing that element's default values.
    """
    t = 1 if frames is None else frames
    out = np.broadcast_to(np.eye(4), (t, 4, 4)).copy()
    for k, op in enumerate(ops):
        v = override.get(k) if override else None
        v = np.broadcast_to(op.values, (t, len(op.values))) if v is None else v
        out = out @ op_matrices(op.kind, v)
    return out[0] if frames is None else out


def hierarchy(doc: Document, nodes: list[Node]) -> Hierarchy:
    """The node graph in our coordinates (Y up, metres): local matrices converted, depths computed."""
    parents = np.array([n.parent for n in nodes], dtype=np.int64)
    depth = np.zeros(len(nodes), dtype=np.int64)
    for i, p in enumerate(parents):
        depth[i] = 0 if p < 0 else depth[p] + 1
    local = np.stack([convert_local(doc, local_matrix(n.ops), n.parent < 0) for n in nodes])
    trs = list(zip(*quat.decompose_matrix(local), strict=True))  # one batched decomposition
    return Hierarchy(parents, depth, trs, local, [n.name for n in nodes])


def convert_local(doc: Document, local: np.ndarray, top: bool) -> np.ndarray:
    """A local matrix ``(..., 4, 4)`` into our coordinates.

    With ``A`` the file-to-ours similarity and ``S`` its unit scale, world matrices become ``A · W · S⁻¹``; that
    holds for the products when a top-level local ``L`` becomes ``A · L · S⁻¹`` and any other ``S · L · S⁻¹``.
    """
    if top:
        return convert_frames(doc, local)
    s = np.diag([doc.meter, doc.meter, doc.meter, 1.0])
    return s @ local @ np.diag([1 / doc.meter, 1 / doc.meter, 1 / doc.meter, 1.0])

"""Small ASCII FBX files written from a description, for the FBX reader's tests (FBX 7.x and 6.1 layouts).

A scene is a list of :class:`Node` (limb nodes, nulls, lights, cameras, meshes) with Euler-XYZ local
transforms in the file's own units and axes, and takes of linear key curves on node translation and rotation.
FBX 7.x writes objects, connections and ``AnimationStack``/``AnimationLayer``/``AnimationCurveNode``/
``AnimationCurve`` objects; FBX 6.1 writes ``Model`` objects with their own ``Properties60`` and ``Takes`` with
per-model ``Channel`` blocks. The expected joint world positions come from :func:`world_positions`, plain
4x4 products of the same descriptions (no reader code).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KTIME = 46186158000  # FBX ticks per second


@dataclass
class Node:
    name: str
    kind: str = "LimbNode"  # LimbNode, Null, Light, Camera, Mesh
    parent: str | None = None
    t: tuple[float, float, float] = (0.0, 0.0, 0.0)
    r: tuple[float, float, float] = (0.0, 0.0, 0.0)  # degrees, XYZ order (R = Rz Ry Rx)
    pre: tuple[float, float, float] = (0.0, 0.0, 0.0)  # PreRotation, degrees


@dataclass
class Curve:
    node: str
    prop: str  # "T" or "R"
    axis: int
    times: list[float]  # seconds
    values: list[float]


@dataclass
class Take:
    name: str
    layers: list[tuple[str, float, list[Curve]]] = field(default_factory=list)  # (layer name, weight, curves)


@dataclass
class Scene:
    nodes: list[Node]
    takes: list[Take]
    unit_cm: float = 1.0  # UnitScaleFactor: centimetres per file unit
    up_axis: int = 1  # 1: Y up, 2: Z up
    fps: float = 24.0


def _rot(deg) -> np.ndarray:
    x, y, z = np.radians(deg)
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _value(curves: list[Curve], node: str, prop: str, axis: int, default: float, t: float) -> float:
    for c in curves:
        if (c.node, c.prop, c.axis) == (node, prop, axis):
            return float(np.interp(t, c.times, c.values))
    return default


def world_positions(sc: Scene, take: Take, names: list[str], times) -> np.ndarray:
    """``(T, J, 3)`` world positions in metres, Y up, by plain matrix products of the description.

    Layers are added (FBX's additive blend of translation and Euler rotation, weights 1) when a take has
    several; the tests use that only with weight 1 layers on disjoint channels or adding offsets.
    """
    by = {n.name: n for n in sc.nodes}
    scale = sc.unit_cm / 100.0
    axes = np.eye(4)
    if sc.up_axis == 2:  # Z up -> Y up: (x, y, z) -> (x, z, -y)
        axes[:3, :3] = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    out = np.zeros((len(times), len(names), 3))
    root = axes @ np.diag([scale, scale, scale, 1.0])
    for i, t in enumerate(times):
        world: dict[str, np.ndarray] = {}
        for j, name in enumerate(names):
            out[i, j] = _world(by, take, root, world, name, t)[:3, 3]
    return out


def _world(by: dict, take: Take, root: np.ndarray, world: dict, name: str, t: float) -> np.ndarray:
    """World matrix of node ``name`` at time ``t`` (memoised in ``world``)."""
    if name in world:
        return world[name]
    n = by[name]
    tv, rv = list(n.t), list(n.r)
    for k in range(3):
        for lname, _w, curves in take.layers:
            base = lname == take.layers[0][0]
            if _has(curves, n.name, "T", k):
                tk = _value(curves, n.name, "T", k, 0.0, t)
                tv[k] = tk if base else tv[k] + tk
            if _has(curves, n.name, "R", k):
                rk = _value(curves, n.name, "R", k, 0.0, t)
                rv[k] = rk if base else rv[k] + rk
    m = np.eye(4)
    m[:3, :3] = _rot(n.pre) @ _rot(rv)
    m[:3, 3] = tv
    parent = root if n.parent is None else _world(by, take, root, world, n.parent, t)
    world[name] = parent @ m
    return world[name]


def _has(curves, node, prop, axis) -> bool:
    return any((c.node, c.prop, c.axis) == (node, prop, axis) for c in curves)


def _ids(sc: Scene) -> dict[str, int]:
    return {n.name: 1000 + k for k, n in enumerate(sc.nodes)}


def _props70(n: Node) -> str:
    rows = [
        f'P: "Lcl Translation", "Lcl Translation", "", "A",{n.t[0]},{n.t[1]},{n.t[2]}',
        f'P: "Lcl Rotation", "Lcl Rotation", "", "A",{n.r[0]},{n.r[1]},{n.r[2]}',
    ]
    if any(n.pre):
        rows += [
            'P: "RotationActive", "bool", "", "",1',
            f'P: "PreRotation", "Vector3D", "Vector", "",{n.pre[0]},{n.pre[1]},{n.pre[2]}',
        ]
    return "\n".join("\t\t\t" + r for r in rows)


def _mesh_geometry(gid: int) -> str:
    verts = "0,0,0, 1,0,0, 1,1,0, 0,1,0"
    return (
        f'\tGeometry: {gid}, "Geometry::quad", "Mesh" {{\n'
        f"\t\tVertices: *12 {{ a: {verts} }}\n"
        f"\t\tPolygonVertexIndex: *4 {{ a: 0,1,2,-4 }}\n"
        "\t}\n"
    )


def write_fbx7(sc: Scene, path, version: int = 7400, extra_objects: str = "", extra_connections: str = "") -> None:
    """Write ``sc`` as ASCII FBX 7.x."""
    ids = _ids(sc)
    obj, con = [], []
    attr_id = 5000
    for n in sc.nodes:
        nid = ids[n.name]
        head = f'\tModel: {nid}, "Model::{n.name}", "{n.kind}" {{\n\t\tVersion: 232\n'
        obj.append(head + f"\t\tProperties70:  {{\n{_props70(n)}\n\t\t}}\n\t}}\n")
        con.append(f'\tC: "OO",{nid},{ids[n.parent] if n.parent else 0}\n')
        if n.kind in ("LimbNode", "Light", "Camera", "Null"):
            attr_id += 1
            cls = {
                "LimbNode": "NodeAttribute",
                "Light": "NodeAttribute",
                "Camera": "NodeAttribute",
                "Null": "NodeAttribute",
            }[n.kind]
            sub = {"LimbNode": "LimbNode", "Light": "Light", "Camera": "Camera", "Null": "Null"}[n.kind]
            obj.append(f'\t{cls}: {attr_id}, "NodeAttribute::{n.name}", "{sub}" {{\n\t\tTypeFlags: "{sub}"\n\t}}\n')
            con.append(f'\tC: "OO",{attr_id},{nid}\n')
        if n.kind == "Mesh":
            attr_id += 1
            obj.append(_mesh_geometry(attr_id))
            con.append(f'\tC: "OO",{attr_id},{nid}\n')
    cid = 20000
    for take in sc.takes:
        cid += 1
        stack = cid
        end = max((max(c.times) for _, _, cs in take.layers for c in cs), default=0.0)
        obj.append(
            f'\tAnimationStack: {stack}, "AnimStack::{take.name}", "" {{\n\t\tProperties70:  {{\n'
            f'\t\t\tP: "LocalStop", "KTime", "Time", "",{int(round(end * KTIME))}\n'
            f'\t\t\tP: "ReferenceStop", "KTime", "Time", "",{int(round(end * KTIME))}\n\t\t}}\n\t}}\n'
        )
        for lname, weight, curves in take.layers:
            cid += 1
            layer = cid
            blend = "" if lname == take.layers[0][0] else '\t\t\tP: "BlendMode", "enum", "", "",1\n'
            obj.append(
                f'\tAnimationLayer: {layer}, "AnimLayer::{lname}", "" {{\n\t\tProperties70:  {{\n'
                f'\t\t\tP: "Weight", "Number", "", "A",{weight * 100}\n{blend}\t\t}}\n\t}}\n'
            )
            con.append(f'\tC: "OO",{layer},{stack}\n')
            groups: dict[tuple[str, str], list[Curve]] = {}
            for c in curves:
                groups.setdefault((c.node, c.prop), []).append(c)
            for (node, prop), cs in groups.items():
                cid += 1
                cn = cid
                full = "Lcl Translation" if prop == "T" else "Lcl Rotation"
                head = f'\tAnimationCurveNode: {cn}, "AnimCurveNode::{prop}", "" {{\n'
                obj.append(head + "\t\tProperties70:  {\n\t\t}\n\t}\n")
                con.append(f'\tC: "OO",{cn},{layer}\n')
                con.append(f'\tC: "OP",{cn},{ids[node]}, "{full}"\n')
                for c in cs:
                    cid += 1
                    times = ",".join(str(int(round(t * KTIME))) for t in c.times)
                    vals = ",".join(str(v) for v in c.values)
                    k = len(c.times)
                    obj.append(
                        f'\tAnimationCurve: {cid}, "AnimCurve::", "" {{\n\t\tDefault: 0\n\t\tKeyVer: 4008\n'
                        f"\t\tKeyTime: *{k} {{ a: {times} }}\n\t\tKeyValueFloat: *{k} {{ a: {vals} }}\n"
                        f"\t\tKeyAttrFlags: *1 {{ a: 260 }}\n\t\tKeyAttrDataFloat: *4 {{ a: 0,0,0,0 }}\n"
                        f"\t\tKeyAttrRefCount: *1 {{ a: {k} }}\n\t}}\n"
                    )
                    con.append(f'\tC: "OP",{cid},{cn}, "d|{"XYZ"[c.axis]}"\n')
    text = (
        f"; FBX {version // 1000}.{version // 100 % 10}.0 project file\n"
        f"FBXHeaderExtension:  {{\n\tFBXHeaderVersion: 1003\n\tFBXVersion: {version}\n}}\n"
        "GlobalSettings:  {\n\tVersion: 1000\n\tProperties70:  {\n"
        f'\t\tP: "UpAxis", "int", "Integer", "",{sc.up_axis}\n\t\tP: "UpAxisSign", "int", "Integer", "",1\n'
        f'\t\tP: "FrontAxis", "int", "Integer", "",{2 if sc.up_axis == 1 else 1}\n'
        f'\t\tP: "FrontAxisSign", "int", "Integer", "",{1 if sc.up_axis == 1 else -1}\n'
        '\t\tP: "CoordAxis", "int", "Integer", "",0\n\t\tP: "CoordAxisSign", "int", "Integer", "",1\n'
        f'\t\tP: "UnitScaleFactor", "double", "Number", "",{sc.unit_cm}\n'
        '\t\tP: "TimeMode", "enum", "", "",11\n'
        f'\t\tP: "CustomFrameRate", "double", "Number", "",{sc.fps}\n'
        "\t}\n}\n"
        "Objects:  {\n" + "".join(obj) + extra_objects + "}\n"
        "Connections:  {\n" + "".join(con) + extra_connections + "}\n"
    )
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def write_fbx61(sc: Scene, path) -> None:
    """Write ``sc`` as ASCII FBX 6.1 (``Properties60``, ``Takes`` with per-model channels; one layer per take)."""
    models, cons = [], []
    for n in sc.nodes:
        rows = [
            f'\t\t\tProperty: "Lcl Translation", "Lcl Translation", "A+",{n.t[0]},{n.t[1]},{n.t[2]}',
            f'\t\t\tProperty: "Lcl Rotation", "Lcl Rotation", "A+",{n.r[0]},{n.r[1]},{n.r[2]}',
        ]
        if any(n.pre):
            rows += [
                '\t\t\tProperty: "RotationActive", "bool", "",1',
                f'\t\t\tProperty: "PreRotation", "Vector3D", "",{n.pre[0]},{n.pre[1]},{n.pre[2]}',
            ]
        kind = "Limb" if n.kind == "LimbNode" else n.kind
        models.append(
            f'\tModel: "Model::{n.name}", "{kind}" {{\n\t\tVersion: 232\n\t\tProperties60:  {{\n'
            + "\n".join(rows)
            + f'\n\t\t}}\n\t\tTypeFlags: "{"Skeleton" if kind == "Limb" else kind}"\n\t}}\n'
        )
        cons.append(f'\tConnect: "OO", "Model::{n.name}", "{"Model::" + n.parent if n.parent else "Model::Scene"}"\n')
    takes = []
    for take in sc.takes:
        (_, _, curves) = take.layers[0]
        end = max(max(c.times) for c in curves)
        blocks = []
        for node in sorted({c.node for c in curves}):
            chans = []
            for prop, full in (("T", "T"), ("R", "R")):
                cs = {c.axis: c for c in curves if c.node == node and c.prop == prop}
                if not cs:
                    continue
                sub = []
                by = {n.name: n for n in sc.nodes}[node]
                for axis in range(3):  # FBX 6 channels list X, Y and Z: an axis without keys holds its value
                    default = (by.t if prop == "T" else by.r)[axis]
                    c = cs.get(axis) or Curve(node, prop, axis, [0.0], [default])
                    keys = ",".join(f"{int(round(t * KTIME))},{v},L" for t, v in zip(c.times, c.values, strict=True))
                    sub.append(
                        f'\t\t\t\t\tChannel: "{"XYZ"[axis]}" {{\n\t\t\t\t\t\tDefault: {c.values[0]}\n'
                        f"\t\t\t\t\t\tKeyVer: 4005\n\t\t\t\t\t\tKeyCount: {len(c.times)}\n"
                        f"\t\t\t\t\t\tKey: {keys}\n\t\t\t\t\t}}\n"
                    )
                chans.append(f'\t\t\t\tChannel: "{full}" {{\n' + "".join(sub) + "\t\t\t\t}\n")
            blocks.append(
                f'\t\tModel: "Model::{node}" {{\n\t\t\tVersion: 1.1\n\t\t\tChannel: "Transform" {{\n'
                + "".join(chans)
                + "\t\t\t}\n\t\t}\n"
            )
        takes.append(
            f'\tTake: "{take.name}" {{\n\t\tFileName: "{take.name}.tak"\n'
            f"\t\tLocalTime: 0,{int(round(end * KTIME))}\n\t\tReferenceTime: 0,{int(round(end * KTIME))}\n"
            + "".join(blocks)
            + "\t}\n"
        )
    text = (
        "; FBX 6.1.0 project file\n"
        "FBXHeaderExtension:  {\n\tFBXHeaderVersion: 1003\n\tFBXVersion: 6100\n}\n"
        "Objects:  {\n" + "".join(models) + "\tGlobalSettings:  {\n\t\tVersion: 1000\n\t\tProperties60:  {\n"
        f'\t\t\tProperty: "UpAxis", "int", "",{sc.up_axis}\n\t\t\tProperty: "UpAxisSign", "int", "",1\n'
        f'\t\t\tProperty: "FrontAxis", "int", "",{2 if sc.up_axis == 1 else 1}\n'
        f'\t\t\tProperty: "FrontAxisSign", "int", "",{1 if sc.up_axis == 1 else -1}\n'
        '\t\t\tProperty: "CoordAxis", "int", "",0\n\t\t\tProperty: "CoordAxisSign", "int", "",1\n'
        f'\t\t\tProperty: "UnitScaleFactor", "double", "",{sc.unit_cm}\n'
        '\t\t\tProperty: "TimeMode", "enum", "",11\n'
        f'\t\t\tProperty: "CustomFrameRate", "double", "",{sc.fps}\n'
        "\t\t}\n\t}\n}\n"
        "Connections:  {\n" + "".join(cons) + "}\n"
        'Takes:  {\n\tCurrent: "' + (sc.takes[0].name if sc.takes else "") + '"\n' + "".join(takes) + "}\n"
    )
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)

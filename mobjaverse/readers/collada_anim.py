"""Collada animations: channels bound to node transform elements, samplers evaluated, clips grouped.

A channel's ``target`` is ``<node id>/<element sid>`` with an optional member: ``.X .Y .Z`` (translate,
scale, rotate axis), ``.ANGLE`` (rotate), ``(i)`` or ``(row)(column)`` (matrix values, row-major). Samplers
follow the Collada 1.4 specification per key segment: ``STEP``, ``LINEAR``, ``BEZIER`` (2D tangents are
``(time, value)`` control points, solved for time; 1D tangents are value control points), ``HERMITE``
(tangents are slopes). Other interpolations (``CARDINAL``, ``BSPLINE``) are evaluated linearly with a
warning. Full 16-value matrix channels are interpolated by their decomposition (translation and scale
linearly, rotation by slerp) and hit the key matrices exactly at key times. Before the first key the first
value holds, after the last the last.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from .. import quat
from .base import IngestError
from .collada_scene import TRANSFORMS, Node
from .collada_xml import Document, finite

_MEMBER = re.compile(r"^([^./()]+)(?:\.(\w+)|((?:\(\s*\d+\s*\))+))?$")
_COMPONENT = {"X": 0, "Y": 1, "Z": 2, "W": 3, "ANGLE": 3, "S": 0, "T": 1, "P": 2, "Q": 3, "U": 0, "V": 1}
KNOWN = ("STEP", "LINEAR", "BEZIER", "HERMITE")


@dataclass
class Channel:
    """Keys of the ``columns`` of one transform element (``op``) of the nodes ``nodes``.

    Attributes:
        times: ``(K,)`` key times in seconds, non-decreasing.
        values: ``(K, C)`` key values.
        interp: ``(K,)`` interpolation of the segment starting at each key.
        in_tan, out_tan: ``(K, C)`` or ``(K, 2C)`` tangents, or None.
    """

    nodes: list[int]
    op: int
    columns: np.ndarray
    kind: str
    times: np.ndarray
    values: np.ndarray
    interp: np.ndarray
    in_tan: np.ndarray | None
    out_tan: np.ndarray | None

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values ``(T, C)`` at times ``t``."""
        times, v, k = self.times, self.values, len(self.times)
        t = np.asarray(t, dtype=np.float64)
        if k == 1:
            return np.repeat(v[:1], len(t), axis=0)
        i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, k - 2)
        dt = times[i + 1] - times[i]
        u = np.clip(np.where(dt > 0, (t - times[i]) / np.where(dt > 0, dt, 1), 0.0), 0.0, 1.0)
        if self.kind == "matrix" and len(self.columns) == 16:
            out = _matrix_lerp(v, i, u)
        else:
            out = v[i] + (v[i + 1] - v[i]) * u[:, None]
        mode = self.interp[i]
        step = mode == "STEP"
        out[step] = v[i[step]]
        for name in ("BEZIER", "HERMITE"):
            sel = mode == name
            if np.any(sel) and self.in_tan is not None and self.out_tan is not None:
                out[sel] = self._curve(name, i[sel], u[sel], t[sel])
        out[t >= times[-1]] = v[-1]
        return out

    def _curve(self, name: str, i: np.ndarray, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        c = self.values.shape[1]
        p0, p3 = self.values[i], self.values[i + 1]
        out_t, in_t = self.out_tan[i], self.in_tan[i + 1]
        if out_t.shape[1] == c:  # 1D tangents: the parameter is the time fraction
            if name == "HERMITE":
                h00, h10, h01, h11 = (2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2)
                return h00[:, None] * p0 + h10[:, None] * out_t + h01[:, None] * p3 + h11[:, None] * in_t
            return _bezier(p0, out_t, in_t, p3, u[:, None])
        t0, t3 = self.times[i], self.times[i + 1]
        res = np.empty_like(p0)
        for j in range(c):
            x1, y1 = out_t[:, 2 * j], out_t[:, 2 * j + 1]
            x2, y2 = in_t[:, 2 * j], in_t[:, 2 * j + 1]
            if name == "HERMITE":  # slopes (dt, dv) as Bezier control points
                x1, y1, x2, y2 = t0 + x1 / 3, p0[:, j] + y1 / 3, t3 - x2 / 3, p3[:, j] - y2 / 3
            # keep the time curve monotonic, as animation tools do, so it has one solution per time
            x1, x2 = np.clip(x1, t0, t3), np.clip(x2, t0, t3)
            s = _solve_bezier(t0, x1, x2, t3, t)
            res[:, j] = _bezier(p0[:, j], y1, y2, p3[:, j], s)
        return res


def _bezier(p0, p1, p2, p3, s):
    m = 1 - s
    return m**3 * p0 + 3 * m * m * s * p1 + 3 * m * s * s * p2 + s**3 * p3


def _solve_bezier(x0, x1, x2, x3, x, iterations: int = 60) -> np.ndarray:
    """The parameter ``s`` with ``bezier(x0..x3, s) == x`` by bisection (the curve is monotonic)."""
    lo, hi = np.zeros_like(x), np.ones_like(x)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = _bezier(x0, x1, x2, x3, mid) < x
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def _matrix_lerp(v: np.ndarray, i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Row-major 4x4 keys ``(K, 16)`` interpolated by decomposition (element-wise where a key is a reflection)."""
    m = v.reshape(-1, 4, 4)
    if np.any(np.linalg.det(m[:, :3, :3]) <= 0):
        return v[i] + (v[i + 1] - v[i]) * u[:, None]
    tr, q, s = quat.decompose_matrix(m)
    out = quat.compose_matrix(
        tr[i] + (tr[i + 1] - tr[i]) * u[:, None], quat.slerp(q[i], q[i + 1], u), s[i] + (s[i + 1] - s[i]) * u[:, None]
    )
    out[:, 3, :] = m[i, 3, :] + (m[i + 1, 3, :] - m[i, 3, :]) * u[:, None]
    exact0, exact1 = u <= 1e-12, u >= 1 - 1e-12
    out[exact0], out[exact1] = m[i[exact0]], m[i[exact1] + 1]
    return out.reshape(-1, 16)


@dataclass
class AnimationClip:
    """A group of channels played together, with its name and time range (None: from the keys)."""

    name: str
    channels: list[Channel]
    start: float | None = None
    end: float | None = None

    def key_range(self) -> tuple[float, float]:
        lo = min(float(c.times[0]) for c in self.channels)
        hi = max(float(c.times[-1]) for c in self.channels)
        return (lo if self.start is None else self.start), (hi if self.end is None else self.end)


def _columns(node: Node, target: str, doc: Document) -> tuple[int, np.ndarray] | None:
    m = _MEMBER.match(target)
    if m is None:
        doc.warnings.append(f"animation target {target!r} is not a node transform address; ignored")
        return None
    sid, member, index = m.groups()
    k = next((k for k, op in enumerate(node.ops) if op.sid == sid), None)
    if k is None:
        return None
    op = node.ops[k]
    n = TRANSFORMS[op.kind]
    if member is None and index is None:
        return k, np.arange(n)
    if member is not None:
        c = _COMPONENT.get(member.upper())
        if c is None or c >= n:
            raise IngestError(
                "bad_reference", f"animation target {target!r}: no member {member!r} on <{op.kind}>", doc.path
            )
        return k, np.array([c])
    idx = [int(x) for x in re.findall(r"\d+", index)]
    flat = idx[0] * 4 + idx[1] if len(idx) == 2 and op.kind == "matrix" else idx[0]
    if len(idx) > 2 or flat >= n:
        raise IngestError("bad_reference", f"animation target {target!r} is out of range for <{op.kind}>", doc.path)
    return k, np.array([flat])


def _channel(doc: Document, ch: ET.Element, nodes: list[Node], by_id: dict[str, list[int]]):
    target = ch.get("target", "")
    what = f"animation channel {target!r}"
    sampler = doc.ref(ch.get("source"), f"{what} source", "sampler")
    node_id, _, rest = target.partition("/")
    if node_id not in by_id:
        if node_id not in doc.ids:
            doc.warnings.append(f"{what} targets unknown id {node_id!r}; ignored")
        return None  # targets a material, camera or light, or a node outside the scene
    bound = _columns(nodes[by_id[node_id][0]], rest, doc)
    if bound is None:
        return None
    op, cols = bound
    data = {}
    for inp in sampler.findall("input"):
        data[inp.get("semantic")] = doc.input_source(inp, what)
    if "INPUT" not in data or "OUTPUT" not in data:
        raise IngestError("bad_animation", f"{what}: sampler has no INPUT or OUTPUT", doc.path)
    times = np.asarray(data["INPUT"], dtype=np.float64)
    values = np.asarray(data["OUTPUT"], dtype=np.float64)
    if times.ndim != 2 or times.shape[1] != 1 or len(times) == 0:
        raise IngestError("bad_animation", f"{what}: INPUT must be one time per key", doc.path)
    times = times[:, 0]
    if values.shape != (len(times), len(cols)):
        raise IngestError(
            "bad_animation",
            f"{what}: OUTPUT is {values.shape[0]}x{values.shape[1]}, expected {len(times)}x{len(cols)}",
            doc.path,
        )
    finite(times, f"{what} key times", doc.path)
    finite(values, f"{what} key values", doc.path)
    if np.any(np.diff(times) < 0):
        raise IngestError("bad_animation", f"{what}: key times decrease", doc.path)
    interp = data.get("INTERPOLATION", ["LINEAR"] * len(times))
    if not isinstance(interp, list) or len(interp) != len(times):
        raise IngestError("bad_animation", f"{what}: INTERPOLATION must name one mode per key", doc.path)
    interp = np.array([s.upper() for s in interp])
    tans = [data.get(s) for s in ("IN_TANGENT", "OUT_TANGENT")]
    curved = np.isin(interp[:-1], ["BEZIER", "HERMITE"])
    if np.any(curved):
        shapes = ((len(times), len(cols)), (len(times), 2 * len(cols)))
        if all(isinstance(t, np.ndarray) and t.shape in shapes for t in tans):
            for t in tans:
                finite(t, f"{what} tangents", doc.path)
        else:
            doc.warnings.append(f"{what}: curved keys without usable tangents are interpolated linearly")
            interp = np.where(np.isin(interp, ["BEZIER", "HERMITE"]), "LINEAR", interp)
            tans = [None, None]
    unknown = sorted(set(interp[:-1].tolist()) - set(KNOWN))
    if unknown:
        doc.warnings.append(f"{what}: {', '.join(unknown)} interpolation approximated linearly")
        interp = np.where(np.isin(interp, KNOWN), interp, "LINEAR")
    kind = nodes[by_id[node_id][0]].ops[op].kind
    return Channel(by_id[node_id], op, cols, kind, times, values, interp, tans[0], tans[1])


def _collect(doc: Document, anim: ET.Element, nodes, by_id, out: list[Channel]) -> None:
    for ch in anim.findall("channel"):
        c = _channel(doc, ch, nodes, by_id)
        if c is not None:
            out.append(c)
    for sub in anim.findall("animation"):
        _collect(doc, sub, nodes, by_id, out)


def load_clips(doc: Document, nodes: list[Node]) -> list[AnimationClip]:
    """The animation clips of the file: one per ``<animation_clip>``, else every animation as one clip."""
    by_id: dict[str, list[int]] = {}
    for i, n in enumerate(nodes):
        if n.id:
            by_id.setdefault(n.id, []).append(i)
    clip_els = doc.root.findall("library_animation_clips/animation_clip")
    clips: list[AnimationClip] = []
    if clip_els:
        for k, ce in enumerate(clip_els):
            channels: list[Channel] = []
            for ia in ce.findall("instance_animation"):
                _collect(
                    doc,
                    doc.ref(ia.get("url"), "animation_clip instance_animation", "animation"),
                    nodes,
                    by_id,
                    channels,
                )
            start = float(ce.get("start", "nan"))
            end = float(ce.get("end", "nan"))
            if channels:
                clips.append(
                    AnimationClip(
                        ce.get("name") or ce.get("id") or f"clip_{k}",
                        channels,
                        start if np.isfinite(start) else None,
                        end if np.isfinite(end) and end >= start else None,
                    )
                )
        return clips
    channels = []
    tops = doc.root.findall("library_animations/animation")
    for a in tops:
        _collect(doc, a, nodes, by_id, channels)
    if channels:
        name = (tops[0].get("name") or tops[0].get("id")) if len(tops) == 1 else None
        clips.append(AnimationClip(name or "default", channels))
    return clips


def animated_locals(nodes: list[Node], channels: list[Channel], t: np.ndarray) -> dict[int, dict[int, np.ndarray]]:
    """``node -> {op index -> (T, n) values}`` at times ``t`` for every node a channel animates."""
    out: dict[int, dict[int, np.ndarray]] = {}
    for ch in channels:
        vals = ch.sample(t)
        for n in ch.nodes:
            ops = out.setdefault(n, {})
            if ch.op not in ops:
                ops[ch.op] = np.repeat(nodes[n].ops[ch.op].values[None], len(t), axis=0)
            ops[ch.op][:, ch.columns] = vals
    return out

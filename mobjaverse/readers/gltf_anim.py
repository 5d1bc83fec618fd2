"""glTF animations: channels read and checked, samplers evaluated (LINEAR with slerp, STEP, CUBICSPLINE).

A channel animates one ``translation``, ``rotation`` or ``scale`` of one node (morph ``weights`` are not part
of the skeleton and are skipped). Sampling follows the glTF 2.0 specification: before the first key the first
value holds, after the last key the last value holds; CUBICSPLINE keys store ``(in-tangent, value, out-tangent)``
and tangents are scaled by the key interval; rotations are renormalised after interpolation.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .. import quat
from .base import IngestError
from .gltf_io import Document, index
from .scene import Hierarchy

PATH_SIZES = {"translation": 3, "rotation": 4, "scale": 3}
INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
#: names converters give animations nobody named ("", "Animation_0", "anim.3", "Take 001", "default", "7").
#: Blender's "Action.001" is not among them: it names a real action (07_nla-anim.gltf has three).
AUTO_NAME = re.compile(r"^\s*(animation|anim|take|default)?[\s_.\-]*\d*\s*$", re.IGNORECASE)


@dataclass
class Channel:
    """One animated property: key ``times (K,)`` and ``values (K, C)``, or ``(K, 3, C)`` for CUBICSPLINE.

    ``times_key`` identifies the key-time accessor: channels that share it are sampled together.
    """

    node: int
    path: str
    interpolation: str
    times: np.ndarray
    values: np.ndarray
    times_key: int = -1

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values ``(T, C)`` at times ``t (T,)``; rotations come back as unit ``(w, x, y, z)``."""
        return sample_keys(self.times, self.values, self.interpolation, self.path == "rotation", t)


def _segments(times: np.ndarray, t: np.ndarray, last: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Key interval ``i`` of each time, the interval length and the fraction ``u`` in [0, 1] into it."""
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, last)
    dt = times[i + 1] - times[i]
    u = np.clip(np.where(dt > 0, (t - times[i]) / np.where(dt > 0, dt, 1), 0.0), 0.0, 1.0)
    return i, dt, u


def sample_keys(
    times: np.ndarray, values: np.ndarray, interpolation: str, rotation: bool, t: np.ndarray
) -> np.ndarray:
    """Sample keys ``times (K,)``, ``values (K, ..., C)`` (``(K, 3, ..., C)`` for CUBICSPLINE) at ``t (T,)``.

    The middle dimensions are channels sampled together (they share the key times); rotations
    (``C = 4``, w first) are slerped and renormalised.
    """
    k = len(times)
    t = np.asarray(t, dtype=np.float64)
    if interpolation == "CUBICSPLINE":
        out = _cubic(times, values, t)
    elif k == 1:
        out = np.repeat(values[:1], len(t), axis=0)
    elif interpolation == "STEP":
        out = values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, k - 1)]
    else:
        i, _, u = _segments(times, t, k - 2)
        a, b = values[i], values[i + 1]
        u = u.reshape((-1,) + (1,) * (values.ndim - 1))
        out = quat.slerp(a, b, u[..., 0]) if rotation else a + (b - a) * u
    return quat.normalize(out) if rotation else out


def _cubic(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Hermite spline of glTF CUBICSPLINE keys ``values (K, 3, ..., C)`` = (in-tangent, value, out-tangent)."""
    k = len(times)
    if k == 1:
        return np.repeat(values[:1, 1], len(t), axis=0)
    i, dt, s = _segments(times, t, k - 2)
    shape = (-1,) + (1,) * (values.ndim - 2)
    s, d = s.reshape(shape), dt.reshape(shape)
    s2, s3 = s * s, s * s * s
    p0, m0 = values[i, 1], values[i, 2] * d
    p1, m1 = values[i + 1, 1], values[i + 1, 0] * d
    return (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1


def sample_channels(channels: list[Channel], t: np.ndarray) -> list[np.ndarray]:
    """Each channel's values ``(T, C)`` at times ``t``; channels sharing key times, interpolation and
    property are sampled in one batched call (exporters usually share one time accessor per animation)."""
    groups: dict[tuple, list[int]] = {}
    for k, ch in enumerate(channels):
        key = (ch.times_key if ch.times_key >= 0 else -1 - k, ch.interpolation, ch.path == "rotation", ch.values.shape)
        groups.setdefault(key, []).append(k)
    out: list[np.ndarray] = [None] * len(channels)  # type: ignore[list-item]
    for (_, interp, rotation, _), ks in groups.items():
        first = channels[ks[0]]
        if len(ks) == 1:
            out[ks[0]] = first.sample(t)
            continue
        values = np.stack([channels[k].values for k in ks], axis=-2)  # (K, [3,] n, C)
        sampled = sample_keys(first.times, values, interp, rotation, t)  # (T, n, C)
        for j, k in enumerate(ks):
            out[k] = sampled[:, j]
    return out


@dataclass
class Animation:
    """One glTF animation: its channels and key-time range in seconds."""

    index: int
    name: str | None
    channels: list[Channel]
    start: float
    end: float

    @property
    def nodes(self) -> set[int]:
        return {c.node for c in self.channels}


def load_animations(doc: Document, h: Hierarchy) -> list[Animation]:
    """Every animation of ``doc`` with at least one node TRS channel, keyframes checked."""
    out = []
    num_nodes = len(h.parents)
    key_times: dict[int, np.ndarray] = {}
    for a_i, anim in enumerate(doc.items("animations")):
        samplers = anim.get("samplers") or []
        channels = []
        for c_i, ch in enumerate(anim.get("channels") or []):
            what = f"animation {a_i} channel {c_i}"
            target = ch.get("target")
            tpath = None if target is None else target.get("path")
            if tpath not in PATH_SIZES or target.get("node") is None:
                continue  # morph weights, or a target only an extension understands
            node = index(target["node"], num_nodes, f"{what} target node", doc.path)
            sampler = samplers[index(ch.get("sampler"), len(samplers), f"{what} sampler", doc.path)]
            interp = sampler.get("interpolation") or "LINEAR"
            if interp not in INTERPOLATIONS:
                raise IngestError("bad_animation", f"{what}: unknown interpolation {interp!r}", doc.path)
            t_index = sampler.get("input")
            times = key_times.get(t_index) if type(t_index) is int else None
            if times is None:  # checked once per key-time accessor: exporters share one across channels
                raw = doc.accessor(t_index)
                if raw.shape[1] != 1 or len(raw) == 0:
                    raise IngestError(
                        "bad_animation", f"{what}: sampler input must be non-empty SCALAR times", doc.path
                    )
                times = np.ascontiguousarray(raw[:, 0], dtype=np.float64)
                if not np.isfinite(times.sum()):  # NaN and infinities propagate into the sum
                    raise IngestError("non_finite", f"{what}: keyframes hold NaN or infinite values", doc.path)
                if len(times) > 1 and (times[1:] < times[:-1]).any():
                    raise IngestError("bad_animation", f"{what}: key times decrease", doc.path)
                times.flags.writeable = False
                if type(t_index) is int:
                    key_times[t_index] = times
            values = doc.accessor(sampler.get("output"))
            size = PATH_SIZES[tpath]
            per_key = 3 if interp == "CUBICSPLINE" else 1
            if values.shape != (len(times) * per_key, size):
                raise IngestError(
                    "bad_animation",
                    f"{what}: {values.shape[0]}x{values.shape[1]} output values for "
                    f"{len(times)} keys of a {size}-vector {interp} sampler",
                    doc.path,
                )
            if not np.isfinite(values.sum()):  # float64 sums of decoded file values cannot overflow
                raise IngestError("non_finite", f"{what}: keyframes hold NaN or infinite values", doc.path)
            values = np.asarray(values, dtype=np.float64)  # decoded read-only; not modified below
            if tpath == "rotation":
                values = quat.from_xyzw(values)
            if per_key == 3:
                values = values.reshape(len(times), 3, size)
            channels.append(Channel(node, tpath, interp, times, values, sampler.get("input")))
        if channels:
            start = min(float(c.times[0]) for c in channels)
            end = max(float(c.times[-1]) for c in channels)
            name = anim.get("name") if isinstance(anim.get("name"), str) else None
            out.append(Animation(a_i, name, channels, start, end))
    return out


def group_animations(anims: list[Animation], rtol: float = 1e-4) -> list[list[Animation]]:
    """Animations grouped into clips: one group per animation, except the per-joint split some exporters write.

    Several animations that carry no real names, animate disjoint nodes and share one time range are one
    motion cut into pieces; they become one group.
    """
    if len(anims) < 2:
        return [[a] for a in anims]
    auto = all(a.name is None or AUTO_NAME.match(a.name) for a in anims)
    seen: set[int] = set()
    disjoint = True
    for a in anims:
        if seen & a.nodes:
            disjoint = False
        seen |= a.nodes
    span = max(abs(anims[0].end - anims[0].start), 1e-6)
    same = all(
        abs(a.start - anims[0].start) <= rtol * span and abs(a.end - anims[0].end) <= rtol * span for a in anims
    )
    return [list(anims)] if auto and disjoint and same else [[a] for a in anims]


def local_matrices(h: Hierarchy, channels: list[Channel], t: np.ndarray) -> dict[int, np.ndarray]:
    """``node -> (T, 4, 4)`` local matrices at times ``t`` for every node a channel animates."""
    per_node: dict[int, dict[str, np.ndarray]] = {}
    for ch, values in zip(channels, sample_channels(channels, t), strict=True):
        per_node.setdefault(ch.node, {})[ch.path] = values
    if not per_node:
        return {}
    n, nodes = len(t), list(per_node)
    tr = np.empty((n, len(nodes), 3))
    rot = np.empty((n, len(nodes), 4))
    sc = np.empty((n, len(nodes), 3))
    for j, node in enumerate(nodes):
        props = per_node[node]
        t0, q0, s0 = h.trs[node]
        tr[:, j] = props.get("translation", t0)
        rot[:, j] = props.get("rotation", q0)
        sc[:, j] = props.get("scale", s0)
    mats = quat.compose_matrix(tr, rot, sc)  # (T, n, 4, 4)
    return {node: mats[:, j] for j, node in enumerate(nodes)}

"""FBX animation curves evaluated as the file defines them; runs inside the Blender environment (numpy only).

Blender 5.0.1's FBX importer reads only each curve's key times and values and treats every curve as linear
(its ``_combine_curve_keyframe_times`` says so), while FBX keys carry their own interpolation: constant,
linear, or cubic with tangent slopes and weights. It then builds each node's transform at the union of key
times and Blender interpolates the resulting quaternions between them, where FBX interpolates the Euler
angles of ``Lcl Rotation``. Both differ from the file between keys (0.5 % to 2 % of the extent on the
shared Maya files).

:func:`resample` fixes both where the Blender path samples: a curve is evaluated by the FBX rules at its key
times and at every output sample time (multiples of ``1 / fps`` counted from 0 and from the curve's first
key), and the importer builds its transforms from those values. Evaluated only at its own keys, Blender's
F-curves are then exact at every time the Blender path samples.

FBX curve rules (the FBX SDK's ``FbxAnimCurve`` key attributes): ``KeyAttrFlags`` per attribute set, shared
by ``KeyAttrRefCount`` consecutive keys; interpolation constant (``0x2``, with ``0x100`` "take the next
key's value"), linear (``0x4``) or cubic (``0x8``). ``KeyAttrDataFloat`` holds four floats per set: the
right slope, the next key's left slope (value per second), and the two tangent weights packed as 16-bit
integers in units of 1/9999 (used when the right or next-left weighted flag, ``0x1000000`` / ``0x2000000``,
is set; 1/3 otherwise). A cubic segment is the Bezier curve through the two keys whose inner control points
sit ``weight * dt`` along each tangent.
"""

from __future__ import annotations

import numpy as np

KTIME_PER_S = 46186158000
INTERP_CONSTANT, INTERP_LINEAR, INTERP_CUBIC = 0x2, 0x4, 0x8
CONSTANT_NEXT = 0x100
TANGENT_AUTO, TANGENT_TCB, TANGENT_USER, TANGENT_BREAK = 0x100, 0x200, 0x400, 0x800
CLAMP, CLAMP_PROGRESSIVE = 0x1000, 0x4000
WEIGHTED_RIGHT, WEIGHTED_NEXT_LEFT = 0x1000000, 0x2000000
DEFAULT_WEIGHT = 1.0 / 3.0
MAX_SAMPLES = 100_000  # per curve; longer curves keep their keys only


def key_attributes(n: int, flags, data, refcount) -> tuple[np.ndarray, np.ndarray]:
    """Per key: its flags ``(n,)`` and ``(n, 4)`` attribute floats, expanded from the shared attribute sets."""
    flags = np.asarray(flags if flags is not None else [], dtype=np.int64).reshape(-1)
    data = np.asarray(data if data is not None else [], dtype=np.float32).reshape(-1)
    counts = np.asarray(refcount if refcount is not None else [], dtype=np.int64).reshape(-1)
    if len(flags) == 0:
        return np.full(n, INTERP_LINEAR, dtype=np.int64), np.zeros((n, 4), dtype=np.float32)
    sets = len(flags)
    data = np.resize(data, sets * 4).reshape(sets, 4) if data.size else np.zeros((sets, 4), np.float32)
    counts = counts[:sets] if len(counts) >= sets else np.ones(sets, np.int64)
    owner = np.repeat(np.arange(sets), np.maximum(counts, 0))
    owner = np.resize(owner, n) if len(owner) else np.zeros(n, np.int64)
    if len(owner) < n:
        owner = np.concatenate([owner, np.full(n - len(owner), sets - 1)])
    return flags[owner[:n]], data[owner[:n]]


def _weights(flags: np.ndarray, data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    packed = data[:, 2].view(np.int32).astype(np.int64)
    right = np.where(flags & WEIGHTED_RIGHT, (packed & 0xFFFF) / 9999.0, DEFAULT_WEIGHT)
    left = np.where(flags & WEIGHTED_NEXT_LEFT, ((packed >> 16) & 0xFFFF) / 9999.0, DEFAULT_WEIGHT)
    return np.clip(right, 0.0, 1.0), np.clip(left, 0.0, 1.0)


def _bezier_param(x: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Solve ``X(s) = x`` on [0, 1] for the Bezier ``X`` with control abscissae 0, x1, x2, 1 (bisection)."""
    lo, hi = np.zeros_like(x), np.ones_like(x)
    for _ in range(40):
        s = 0.5 * (lo + hi)
        xs = 3 * (1 - s) ** 2 * s * x1 + 3 * (1 - s) * s * s * x2 + s**3
        below = xs < x
        lo, hi = np.where(below, s, lo), np.where(below, hi, s)
    return 0.5 * (lo + hi)


def _auto_slopes(times: np.ndarray, values: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left slopes (value per second) of auto keys: cardinal, ``(v[k+1] - v[k-1]) / (t[k+1] - t[k-1])``,
    flat at the curve's ends and, for clamped keys, at a local extremum or a value equal to a neighbour's."""
    n = len(times)
    ts = times / KTIME_PER_S
    slope = np.zeros(n)
    if n > 2:
        slope[1:-1] = (values[2:] - values[:-2]) / np.maximum(ts[2:] - ts[:-2], 1e-12)
        before, after = values[1:-1] - values[:-2], values[2:] - values[1:-1]
        flat = (before * after <= 0) & ((flags[1:-1] & (CLAMP | CLAMP_PROGRESSIVE)) != 0)
        slope[1:-1] = np.where(flat, 0.0, slope[1:-1])
    return slope, slope


def evaluate(times: np.ndarray, values: np.ndarray, flags: np.ndarray, data: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The curve's value at times ``t`` (same unit as ``times``; slopes are per second of FBX time)."""
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(times)
    if n == 1:
        return np.full(len(t), values[0])
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, n - 2)
    t0, t1 = times[k], times[k + 1]
    v0, v1 = values[k], values[k + 1]
    dt = t1 - t0
    u = np.clip((t - t0) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
    f = flags[k]
    out = v0 + (v1 - v0) * u  # linear
    const = (f & INTERP_CONSTANT) != 0
    out = np.where(const, np.where(f & CONSTANT_NEXT, v1, v0), out)
    cubic = ((f & INTERP_CUBIC) != 0) & ~const
    if cubic.any():
        w_right, w_left = _weights(flags, data)
        dt_s = dt / KTIME_PER_S
        wr, wl = w_right[k], w_left[k]  # the right weight of key k and the next-left weight it stores
        slope_r, slope_l = data[k, 0].astype(np.float64), data[k, 1].astype(np.float64)
        auto = (flags & TANGENT_AUTO) != 0
        if auto.any():  # auto keys: slopes from the neighbours (files need not store them)
            a_right, a_left = _auto_slopes(times, values, flags)
            slope_r = np.where(auto[k], a_right[k], slope_r)
            slope_l = np.where(auto[np.minimum(k + 1, n - 1)], a_left[np.minimum(k + 1, n - 1)], slope_l)
        x1, x2 = wr, 1.0 - wl
        weighted = np.abs(x1 - DEFAULT_WEIGHT) + np.abs(x2 - 2 * DEFAULT_WEIGHT) > 1e-6
        s = np.where(weighted, _bezier_param(u, x1, x2), u)
        p1 = v0 + slope_r * wr * dt_s
        p2 = v1 - slope_l * wl * dt_s
        bez = (1 - s) ** 3 * v0 + 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s * s * p2 + s**3 * v1
        out = np.where(cubic, bez, out)
    out = np.where(t <= times[0], values[0], out)
    return np.where(t >= times[-1], values[-1], out)


def sample_times(times: np.ndarray, fps: float, origins=()) -> np.ndarray:
    """The curve's key times plus every output sample time inside its range.

    Output samples are multiples of ``1 / fps`` counted from time 0, from the curve's first key and from each
    of ``origins`` (the start of the take the curve belongs to: the Blender path's grid starts there).
    """
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 2 or fps <= 0:
        return times
    step = KTIME_PER_S / fps
    lo, hi = times[0], times[-1]
    if (hi - lo) / step + 2 > MAX_SAMPLES:
        return times
    grids = []
    for origin in (0.0, lo, *origins):
        first, last = np.ceil((lo - origin) / step - 1e-9), np.floor((hi - origin) / step + 1e-9)
        grids.append(origin + np.arange(first, last + 1) * step)
    extra = np.unique(np.concatenate(grids))
    extra = extra[(extra >= lo) & (extra <= hi)]
    # a sample within a microsecond of a key is that key; keys are kept as they are
    near = np.clip(np.searchsorted(times, extra), 1, len(times) - 1)
    gap = np.minimum(np.abs(extra - times[near - 1]), np.abs(extra - times[near]))
    extra = extra[gap > KTIME_PER_S * 1e-6]
    if len(extra) > 1:
        extra = extra[np.concatenate([[True], np.diff(extra) > KTIME_PER_S * 1e-6])]
    return np.union1d(times, extra)

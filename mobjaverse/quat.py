"""Quaternion and rotation maths in numpy: the one place the convention lives.

Convention (see docs/conventions.md): unit quaternions, **scalar first** ``(w, x, y, z)``, right-handed,
active rotations, ``qmul(a, b)`` applies ``b`` first then ``a`` (so ``R(qmul(a, b)) = R(a) @ R(b)``).
Every function is batched over any leading dimensions ``(..., 4)``; libraries that use ``(x, y, z, w)``
(scipy, roma) are converted at the boundary with :func:`from_xyzw` / :func:`to_xyzw`.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)

#: The axis maps readers apply at the boundary (a proper rotation each): Z up (Blender, many FBX, USD with
#: ``upAxis Z``, Collada ``Z_UP``) ``(x, y, z) -> (x, z, -y)``, and Collada's ``X_UP`` ``(x, y, z) -> (-y, x, z)``.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
X_UP_TO_Y_UP = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _check(q: np.ndarray, last: int, name: str = "q") -> np.ndarray:
    q = np.asarray(q)
    if q.shape[-1:] != (last,):
        raise ValueError(f"{name} must have shape (..., {last}), got {q.shape}")
    return q


def identity(shape: tuple[int, ...] = (), dtype=np.float32) -> np.ndarray:
    """Identity quaternions of shape ``shape + (4,)``."""
    out = np.zeros(tuple(shape) + (4,), dtype=dtype)
    out[..., 0] = 1
    return out


def normalize(q: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Scale to unit norm; a zero quaternion becomes the identity."""
    q = _check(q, 4)
    n = np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))  # what np.linalg.norm computes, without its checks
    out = q / np.maximum(n, eps)
    small = n[..., 0] <= eps
    if small.any():
        out[small] = np.array([1, 0, 0, 0], dtype=out.dtype)
    return out


def conj(q: np.ndarray) -> np.ndarray:
    """Conjugate, the inverse of a unit quaternion."""
    q = _check(q, 4)
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


inv = conj


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` then ``a``), broadcast over leading dims."""
    a = _check(a, 4, "a")
    b = _check(b, 4, "b")
    aw, ax, ay, az = (a[..., k] for k in range(4))
    bw, bx, by, bz = (b[..., k] for k in range(4))
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), np.result_type(a, b))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``: ``v + w t + u × t``, ``t = 2 u × v``."""
    q = _check(q, 4)
    v = _check(v, 3, "v")
    w, x, y, z = (q[..., k] for k in range(4))
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,), np.result_type(q, v))
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` to rotation matrices ``(..., 3, 3)``."""
    q = normalize(_check(q, 4))
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` to unit quaternions with ``w >= 0``.

    Picks the best-conditioned of the four branches per element (Shepperd's method), so it is
    accurate near 180-degree rotations too. Matrices with scale are orthonormalised first by SVD.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {m.shape}")
    m = orthonormalize(m)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=-1)
    best = np.argmax(cand, axis=-1)
    q = np.empty((m.shape[0], 4))
    for k in range(4):
        sel = best == k
        if not np.any(sel):
            continue
        r = m[sel]
        if k == 0:
            s = np.sqrt(np.maximum(1.0 + tr[sel], 1e-300)) * 2
            q[sel] = np.stack(
                [
                    0.25 * s,
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                ],
                axis=-1,
            )
        elif k == 1:
            s = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], 1e-300)) * 2
            q[sel] = np.stack(
                [
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    0.25 * s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                ],
                axis=-1,
            )
        elif k == 2:
            s = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], 1e-300)) * 2
            q[sel] = np.stack(
                [
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    0.25 * s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                ],
                axis=-1,
            )
        else:
            s = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], 1e-300)) * 2
            q[sel] = np.stack(
                [
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                    0.25 * s,
                ],
                axis=-1,
            )
    q = normalize(q)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(shape + (4,))


def _polar(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def _det3(m: np.ndarray) -> np.ndarray:
    """Determinants of ``(..., 3, 3)`` matrices, by the triple product of the columns."""
    c0, c1, c2 = m[..., :, 0], m[..., :, 1], m[..., :, 2]
    return (
        c0[..., 0] * (c1[..., 1] * c2[..., 2] - c1[..., 2] * c2[..., 1])
        - c0[..., 1] * (c1[..., 0] * c2[..., 2] - c1[..., 2] * c2[..., 0])
        + c0[..., 2] * (c1[..., 0] * c2[..., 1] - c1[..., 1] * c2[..., 0])
    )


def orthonormalize(m: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Nearest rotation matrix (polar decomposition); a reflection is flipped to a rotation.

    A rotation times a positive diagonal scale ``R · S`` (what readers meet almost always) has polar factor
    ``R``: its columns divided by their norms. That fast path is taken wherever the normalised columns are
    orthonormal to ``tol`` (float32 file data sits ~1e-7 off), followed by one Newton-Schulz step
    ``X (3I - XᵀX) / 2`` that makes them orthonormal to ~tol²; the other matrices (shear, reflection,
    degenerate scale) go through the SVD.
    """
    m = np.asarray(m, dtype=np.float64)
    n = np.sqrt(np.einsum("...ij,...ij->...j", m, m))[..., None, :]
    ok = n.min(axis=-1) > 1e-300
    r = m / np.where(n > 1e-300, n, 1.0)
    gram = np.swapaxes(r, -1, -2) @ r
    err = np.abs(gram - np.eye(3)).reshape(m.shape[:-2] + (9,)).max(-1)
    r = 0.5 * (r @ (3.0 * np.eye(3) - gram))
    bad = (err > tol) | (_det3(r) <= 0) | ~ok[..., 0]
    if np.any(bad):
        r[bad] = _polar(m[bad])
    return r


def decompose_matrix(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split affine ``(..., 4, 4)`` matrices into translation ``(..., 3)``, rotation ``(..., 4)``, scale ``(..., 3)``.

    Scale is the column norms (sign folded into the rotation by :func:`orthonormalize`); shear is dropped.
    """
    mat = np.asarray(mat, dtype=np.float64)
    if mat.shape[-2:] != (4, 4):
        raise ValueError(f"mat must have shape (..., 4, 4), got {mat.shape}")
    lin = mat[..., :3, :3]
    scale = np.linalg.norm(lin, axis=-2)
    return mat[..., :3, 3].copy(), from_matrix(lin), scale


def compose_matrix(t: np.ndarray, q: np.ndarray, s: np.ndarray | None = None) -> np.ndarray:
    """Build ``(..., 4, 4)`` from translation ``(..., 3)``, rotation ``(..., 4)`` and optional scale ``(..., 3)``."""
    r = to_matrix(q)
    if s is not None:
        r = r * np.asarray(s)[..., None, :]
    out = np.zeros(r.shape[:-2] + (4, 4), dtype=np.float64)
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1
    return out


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc; ``t`` broadcasts against ``a[..., :1]``."""
    a = normalize(_check(a, 4, "a"))
    b = normalize(_check(b, 4, "b"))
    t = np.asarray(t, dtype=np.float64)
    if t.ndim == a.ndim - 1 or t.ndim == 0:
        t = t[..., None] if t.ndim else t
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    wa = np.where(small, 1 - t, np.sin((1 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions from unit axes ``(..., 3)`` and angles ``(...)`` in radians."""
    axis = _check(axis, 3, "axis")
    angle = np.asarray(angle)[..., None]
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = axis / np.maximum(n, 1e-12)
    return np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], axis=-1)


_AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def from_euler(angles: np.ndarray, order: str, degrees: bool = True) -> np.ndarray:
    """Intrinsic Euler angles to quaternions.

    Args:
        angles: ``(..., 3)`` angles, the k-th about axis ``order[k]``.
        order: three letters such as ``"ZXY"``: the rotation is ``R = R_order[0] @ R_order[1] @ R_order[2]``
            (BVH's convention: channels listed left to right, applied to the vector right to left).
        degrees: whether ``angles`` are in degrees.
    """
    angles = _check(angles, 3, "angles")
    order = order.upper()
    if len(order) != 3 or any(c not in _AXES for c in order):
        raise ValueError(f"Euler order must be three of X, Y, Z, got {order!r}")
    a = np.deg2rad(angles) if degrees else np.asarray(angles, dtype=np.float64)
    q = identity(a.shape[:-1], dtype=np.float64)
    for k, c in enumerate(order):
        q = mul(q, from_axis_angle(np.broadcast_to(_AXES[c], a.shape[:-1] + (3,)), a[..., k]))
    return q


def to_euler(q: np.ndarray, order: str = "ZXY", degrees: bool = True) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` to intrinsic Euler angles ``(..., 3)``, the inverse of :func:`from_euler`
    (``R = R_order[0] · R_order[1] · R_order[2]``).

    The middle angle lies in [-90, 90] degrees; at gimbal lock the last angle is set to 0.
    """
    order = order.upper()
    if len(order) != 3 or set(order) != set("XYZ"):
        raise ValueError(f"order must be a permutation of XYZ, got {order!r}")
    i, j, k = ("XYZ".index(c) for c in order)
    e = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0  # parity of the axis permutation
    r = to_matrix(np.asarray(q, dtype=np.float64))
    cb = np.hypot(r[..., i, i], r[..., i, j])
    b = np.arctan2(e * r[..., i, k], cb)
    a = np.arctan2(-e * r[..., j, k], r[..., k, k])
    c = np.arctan2(-e * r[..., i, j], r[..., i, i])
    # Gimbal lock: only a ± c is defined; put it all in a (R_i(a) R_j(±90°) with c = 0).
    lock = cb < 1e-9
    a = np.where(lock, np.arctan2(e * r[..., k, j], r[..., j, j]), a)  # column j of R is R_i(a) e_j
    c = np.where(lock, 0.0, c)
    out = np.stack([a, b, c], axis=-1)
    return np.rad2deg(out) if degrees else out


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3), ``2 acos(|<a, b>|)`` in radians."""
    dot = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def max_angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """``angle_between(a, b).max()`` without an arccos per element: arccos decreases, so the largest angle is
    that of the smallest ``|<a, b>|`` (0.0 for empty inputs)."""
    dot = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    if dot.size == 0:
        return 0.0
    return float(2.0 * np.arccos(np.clip(dot.min(), 0.0, 1.0)))


def from_xyzw(q: np.ndarray) -> np.ndarray:
    """Scalar-last ``(x, y, z, w)`` to our scalar-first order."""
    q = _check(q, 4)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def to_xyzw(q: np.ndarray) -> np.ndarray:
    """Our scalar-first order to scalar-last ``(x, y, z, w)``."""
    q = _check(q, 4)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def canonical(q: np.ndarray) -> np.ndarray:
    """Pick the representative with ``w >= 0`` (q and -q are the same rotation)."""
    q = _check(q, 4)
    return np.where(q[..., :1] < 0, -q, q)

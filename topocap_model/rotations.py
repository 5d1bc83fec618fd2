"""Differentiable rotation maths in torch: the model's one place for the rotation convention.

Convention (docs/conventions.md, the same as :mod:`mobjaverse.quat`): unit quaternions **scalar first**
``(w, x, y, z)``, right-handed, active; ``mul(a, b)`` applies ``b`` first, so ``R(mul(a, b)) = R(a) @ R(b)``.
The 6D rotation is the **first two columns** of the rotation matrix, flattened column by column
``(m00, m10, m20, m01, m11, m21)``. Every function is batched over any leading dimensions and keeps the
input dtype (float32 or float64).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _check(x: torch.Tensor, last: int, name: str) -> torch.Tensor:
    if x.shape[-1:] != (last,):
        raise ValueError(f"{name} must have shape (..., {last}), got {tuple(x.shape)}")
    return x


def identity(shape: tuple[int, ...], dtype=torch.float32, device=None) -> torch.Tensor:
    """Identity quaternions of shape ``shape + (4,)``."""
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 0] = 1
    return q


def normalize(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit quaternions ``(..., 4)``; a (near) zero quaternion becomes the identity, with finite gradients."""
    _check(q, 4, "q")
    n = q.norm(dim=-1, keepdim=True)
    ident = torch.zeros_like(q)
    ident[..., 0] = 1
    return torch.where(n > eps, q / n.clamp_min(eps), ident)


def conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(..., 4)``: the inverse of a unit quaternion."""
    _check(q, 4, "q")
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of ``(..., 4)`` tensors (broadcast)."""
    _check(a, 4, "a")
    _check(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)`` (broadcast)."""
    _check(q, 4, "q")
    _check(v, 3, "v")
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` to rotation matrices ``(..., 3, 3)``."""
    w, x, y, z = normalize(q).unbind(-1)
    m = torch.stack(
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
        dim=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` to unit quaternions with ``w >= 0``.

    Computes all four branches of Shepperd's method and keeps, per element, the one with the largest
    (best-conditioned) denominator, so it stays accurate near 180-degree rotations. Differentiable.
    """
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {tuple(m.shape)}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # sq[k] = 4 q_k^2; branch k divides by s_k = 4 |q_k|, the best-conditioned branch has the largest sq.
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    s = 2.0 * torch.sqrt(sq.clamp_min(1e-12))  # (..., 4)
    cand = (
        torch.stack(
            [
                torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
                torch.stack([m21 - m12, sq[..., 1], m01 + m10, m02 + m20], -1),
                torch.stack([m02 - m20, m01 + m10, sq[..., 2], m12 + m21], -1),
                torch.stack([m10 - m01, m02 + m20, m12 + m21, sq[..., 3]], -1),
            ],
            dim=-2,
        )
        / s[..., None]
    )  # (..., 4 branches, 4)
    best = sq.argmax(dim=-1)  # (...)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = normalize(q)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` to the 6D representation ``(..., 6)``: the first two columns, column by column."""
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {tuple(m.shape)}")
    return m[..., :, :2].transpose(-1, -2).reshape(m.shape[:-2] + (6,))


def matrix_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """6D ``(..., 6)`` to rotation matrices ``(..., 3, 3)`` by Gram-Schmidt on the two columns."""
    _check(d6, 6, "d6")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=1e-8)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def quat_to_6d(q: torch.Tensor) -> torch.Tensor:
    """Quaternions ``(..., 4)`` to 6D ``(..., 6)``."""
    return matrix_to_6d(to_matrix(q))


def quat_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """6D ``(..., 6)`` to unit quaternions ``(..., 4)`` with ``w >= 0``."""
    return from_matrix(matrix_from_6d(d6))


def geodesic(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Angle on SO(3) between unit quaternions, ``2 acos(|<a, b>|)`` in radians, shape ``(...)``.

    The dot product is clamped below 1 so the gradient stays finite at zero distance.
    """
    dot = (normalize(a) * normalize(b)).sum(-1).abs()
    return 2.0 * torch.acos(dot.clamp(0.0, 1.0 - eps))

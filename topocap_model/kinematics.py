"""Batched, differentiable elastic FK and analytic IK in torch (docs/conventions.md), on padded batches.

For joint ``i`` with parent ``f`` (the root, and every padded joint, takes ``m_f = m*_f = I``, ``p_f = p*_f = 0``)::

    m*[t,i] = m*[t,f] · m_f⁻¹ · m_i · r[t,i]
    p*[t,i] = p*[t,f] + (m*[t,f] · m_f⁻¹) · ((p_i − p_f) + m_i · o[t,i])

    r̂[t,i] = m_i⁻¹ · m_f · (m*[t,f])⁻¹ · m*[t,i]
    ô[t,i] = m_i⁻¹ · ( m_f · (m*[t,f])⁻¹ · (p*[t,i] − p*[t,f]) − (p_i − p_f) )

Batches follow the batch contract: ``(B, T, J, ·)`` tensors with per-sample ``parents (B, J)``, ``-1`` for the
root and for padded joints. FK splits into a per-joint-frame part without dependencies (``m_f⁻¹ m_i r`` and the
parent-frame bone ``m_f⁻¹ (p_i − p_f + m_i o)``), computed at once over the whole batch, and a chain part that
iterates over **tree depth levels** of all samples together: the Python loop runs ``max depth + 1`` times.

Speed: the chain part works on a joint-major layout (joints of every sample sorted by depth, frames
contiguous) with each quaternion component in its own plane, so every elementwise op streams contiguous
memory and a level reads its parents with one ``index_select`` per component.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from . import rotations as R


@dataclass(frozen=True)
class LevelPlan:
    """Joints of a padded batch sorted by tree depth (depends on ``parents`` only; reusable).

    Attributes:
        order: ``(B*J,)`` flat joint indices ``b*J + j`` sorted by depth.
        inverse: ``(B*J,)`` position of each flat joint in ``order``.
        bounds: level ``d`` occupies ``order[bounds[d]:bounds[d+1]]``.
        parent_rows: for each level ``d >= 1``, the row of each joint's parent inside level ``d - 1``.
    """

    order: torch.Tensor
    inverse: torch.Tensor
    bounds: tuple[int, ...]
    parent_rows: tuple[torch.Tensor, ...]

    @property
    def num_levels(self) -> int:
        return len(self.bounds) - 1


def check_parents(parents: torch.Tensor) -> None:
    """ValueError unless ``parents (B, J)`` has each parent before its child (or ``-1``)."""
    if parents.ndim != 2:
        raise ValueError(f"parents must have shape (B, J), got {tuple(parents.shape)}")
    j = torch.arange(parents.shape[1], device=parents.device)
    if bool(((parents < -1) | (parents >= j)).any()):
        raise ValueError("parents must satisfy -1 <= parents[b, j] < j (topologically sorted, -1 for roots/padding)")


def joint_depths(parents: torch.Tensor) -> torch.Tensor:
    """Tree depth ``(B, J)`` of each joint (roots and padded joints 0), by max-depth rounds of a gather."""
    check_parents(parents)
    is_root = parents < 0
    par = parents.clamp_min(0)
    depth = torch.zeros_like(parents)
    while True:
        new = torch.where(is_root, 0, depth.gather(1, par) + 1)
        if torch.equal(new, depth):
            return depth
        depth = new


def level_plan(parents: torch.Tensor, depth: torch.Tensor | None = None) -> LevelPlan:
    """The depth-level plan of a batch of skeletons ``parents (B, J)`` (``depth`` if known saves its rounds)."""
    depth = joint_depths(parents) if depth is None else depth
    b, j = parents.shape
    flat_depth = depth.reshape(-1)
    order = torch.argsort(flat_depth, stable=True)  # (N,)
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(len(order), device=order.device)
    counts = torch.bincount(flat_depth, minlength=1).tolist()
    bounds = [0]
    for c in counts:
        bounds.append(bounds[-1] + c)
    offs = torch.arange(b, device=parents.device)[:, None] * j
    flat_parent = (parents.clamp_min(0) + offs).reshape(-1)  # (N,) flat index of each joint's parent
    parent_rows = []
    for d in range(1, len(counts)):
        rows = order[bounds[d] : bounds[d + 1]]
        parent_rows.append(inverse[flat_parent[rows]] - bounds[d - 1])
    return LevelPlan(order, inverse, tuple(bounds), tuple(parent_rows))


def _check_batch(parents, rest_rot, rest_pos, a, a_last, b, b_last, names):
    if parents.ndim != 2:
        raise ValueError(f"parents must have shape (B, J), got {tuple(parents.shape)}")
    bsz, j = parents.shape
    for x, shape, name in ((rest_rot, (bsz, j, 4), "rest_rotations"), (rest_pos, (bsz, j, 3), "rest_positions")):
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
    if a.ndim != 4 or a.shape[0] != bsz or a.shape[2] != j or a.shape[3] != a_last:
        raise ValueError(f"{names[0]} must have shape (B={bsz}, T, J={j}, {a_last}), got {tuple(a.shape)}")
    if b is not None and tuple(b.shape) != tuple(a.shape[:3]) + (b_last,):
        raise ValueError(f"{names[1]} must have shape {tuple(a.shape[:3]) + (b_last,)}, got {tuple(b.shape)}")


def parent_rest(parents: torch.Tensor, rest_rot: torch.Tensor, rest_pos: torch.Tensor):
    """Rest orientation ``(B, J, 4)`` and position ``(B, J, 3)`` of each joint's parent (I and 0 for roots)."""
    is_root = (parents < 0)[..., None]
    par = parents.clamp_min(0)
    m_f = torch.where(is_root, R.identity((), rest_rot.dtype, rest_rot.device), _gather(rest_rot, par))
    p_f = torch.where(is_root, torch.zeros((), dtype=rest_pos.dtype, device=rest_pos.device), _gather(rest_pos, par))
    return m_f, p_f


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[b, idx[b, j]]`` for ``x (B, J, C)`` and ``idx (B, J)``."""
    return x.gather(1, idx[..., None].expand(*idx.shape, x.shape[-1]))


# Quaternion maths on component planes (tuples of same-shape tensors), the chain's inner loop. addcmul fuses a
# multiply and an add into one op: at the level sizes here the cost is per op, not per element.
def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    mac = torch.addcmul
    return (
        mac(mac(mac(aw * bw, ax, bx, value=-1), ay, by, value=-1), az, bz, value=-1),
        mac(mac(mac(aw * bx, ax, bw), ay, bz), az, by, value=-1),
        mac(mac(mac(aw * by, ax, bz, value=-1), ay, bw), az, bx),
        mac(mac(mac(aw * bz, ax, by), ay, bx, value=-1), az, bw),
    )


def _qrot(q, v):
    """``v + 2 w (u × v) + 2 u × (u × v)`` with ``q = (w, u)``."""
    w, x, y, z = q
    vx, vy, vz = v
    mac = torch.addcmul
    tx = mac(y * vz, z, vy, value=-1)
    ty = mac(z * vx, x, vz, value=-1)
    tz = mac(x * vy, y, vx, value=-1)
    return (
        torch.add(vx, mac(mac(w * tx, y, tz), z, ty, value=-1), alpha=2),
        torch.add(vy, mac(mac(w * ty, z, tx), x, tz, value=-1), alpha=2),
        torch.add(vz, mac(mac(w * tz, x, ty), y, tx, value=-1), alpha=2),
    )


def _level_step(parent_rows, r, o, rel, bone):
    """Globals ``(n, 7, T)`` of one level from its parents' globals ``(n, 7, T)`` (or ``(n, 7, 1)`` identity),
    local rotations ``r (n, 4, T)``, offsets ``o (n, 3, T)``, ``rel = m_f⁻¹ m_i (n, 4)``, ``bone (n, 3)``."""
    rel_c = tuple(rel[:, k : k + 1] for k in range(4))  # 4 x (n, 1)
    lr = _qmul(rel_c, r.unbind(1))  # 4 x (n, T): m_f⁻¹ m_i r
    lp = tuple(bone[:, k : k + 1] + v for k, v in enumerate(_qrot(rel_c, o.unbind(1))))  # m_f⁻¹ (p_i − p_f + m_i o)
    prev = parent_rows.unbind(1)
    pr, pp = prev[:4], prev[4:]
    gr = _qmul(pr, lr)  # 4 x (n, T)
    gp = tuple(a + b for a, b in zip(pp, _qrot(pr, lp), strict=True))  # 3 x (n, T)
    return torch.stack(gr + gp, 1)  # (n, 7, T)


_COMPILED_STEP = None


def _compiled_step():
    global _COMPILED_STEP
    if _COMPILED_STEP is None:
        _COMPILED_STEP = torch.compile(_level_step, dynamic=True)
    return _COMPILED_STEP


def forward(
    parents, rest_rot, rest_pos, rotations, offsets=None, plan: LevelPlan | None = None, compile: bool = False
):
    """Posed global orientations and positions of a padded batch.

    Args:
        parents: ``(B, J)`` int, ``-1`` for the root and padded joints, else ``parents[b, j] < j``.
        rest_rot: ``(B, J, 4)`` rest global orientations ``m``.
        rest_pos: ``(B, J, 3)`` rest global positions ``p``.
        rotations: ``(B, T, J, 4)`` local rotations ``r``.
        offsets: ``(B, T, J, 3)`` elastic offsets ``o`` (zero when None).
        plan: :func:`level_plan` of ``parents`` (computed when None).
        compile: run each level's step through ``torch.compile`` (one fused kernel per level; the first
            call compiles for tens of seconds, shapes are dynamic so new batch sizes do not recompile).

    Returns:
        ``(m*, p*)`` of shapes ``(B, T, J, 4)`` and ``(B, T, J, 3)`` in the input dtype (strided views of
        one joint-major buffer; call ``.contiguous()`` if a consumer needs it).
    """
    _check_batch(parents, rest_rot, rest_pos, rotations, 4, offsets, 3, ("rotations", "offsets"))
    bsz, t, j, _ = rotations.shape
    plan = level_plan(parents) if plan is None else plan
    step = _compiled_step() if compile else _level_step
    m_f, p_f = parent_rest(parents, rest_rot, rest_pos)
    inv_f = R.conj(m_f)
    rel = R.mul(inv_f, rest_rot).reshape(-1, 4)[plan.order]  # (N, 4) m_f⁻¹ m_i, depth-sorted
    bone = R.rotate(inv_f, rest_pos - p_f).reshape(-1, 3)[plan.order]  # (N, 3) m_f⁻¹ (p_i − p_f)
    r_jm = rotations.permute(0, 2, 3, 1).reshape(bsz * j, 4, t)  # (N, 4, T) joint-major copy
    if offsets is None:
        o_jm = rotations.new_zeros(1, 3, 1).expand(bsz * j, 3, t)
    else:
        o_jm = offsets.permute(0, 2, 3, 1).reshape(bsz * j, 3, t)  # (N, 3, T)
    out = rotations.new_empty(bsz * j, 7, t)  # rotation then position planes, batch order
    root = rotations.new_tensor([1.0, 0, 0, 0, 0, 0, 0])[None, :, None]  # (1, 7, 1) identity parent
    prev = None
    # Per level every tensor is (n_d, T): small enough to stay in cache, large enough to amortise op overhead.
    for d in range(plan.num_levels):
        lo, hi = plan.bounds[d], plan.bounds[d + 1]
        idx = plan.order[lo:hi]  # (n_d,) flat joints of this level
        parent_rows = root.expand(hi - lo, 7, 1) if d == 0 else prev.index_select(0, plan.parent_rows[d - 1])
        prev = step(parent_rows, r_jm.index_select(0, idx), o_jm.index_select(0, idx), rel[lo:hi], bone[lo:hi])
        out = (
            out.index_copy(0, idx, prev)
            if torch.is_grad_enabled() and prev.requires_grad
            else out.index_copy_(0, idx, prev)
        )
    out = out.view(bsz, j, 7, t)
    return out[:, :, :4].permute(0, 3, 1, 2), out[:, :, 4:].permute(0, 3, 1, 2)


@dataclass(frozen=True)
class AncestorPlan:
    """Pointer-doubling plan of a padded batch (depends on ``parents`` only; reusable).

    Attributes:
        jumps: per round ``k``, the flat row ``b*J + j`` of each joint's ancestor ``2^k`` levels up, ``N = B*J``
            (an identity row) where there is none; ``N`` maps to itself. ``ceil(log2(max depth + 1))`` rounds.
    """

    jumps: tuple[torch.Tensor, ...]


def ancestor_plan(parents: torch.Tensor) -> AncestorPlan:
    """The :func:`forward_doubling` plan of ``parents (B, J)``."""
    b, j = parents.shape
    n = b * j
    offs = torch.arange(b, device=parents.device)[:, None] * j
    anc = torch.where(parents >= 0, parents + offs, n).reshape(-1)  # (N,)
    anc = torch.cat([anc, anc.new_tensor([n])])  # (N + 1,) the identity row points at itself
    jumps = []
    if torch.compiler.is_compiling():
        # No data-dependent loop under torch.compile: enough rounds for any tree of J joints (depth <= J - 1).
        # A round past a joint's root composes it with the identity row, which leaves it exactly unchanged.
        for _ in range(math.ceil(math.log2(j)) if j > 1 else 0):
            jumps.append(anc)
            anc = anc[anc]
        return AncestorPlan(tuple(jumps))
    check_parents(parents)
    while bool((anc[:n] < n).any()):
        jumps.append(anc)
        anc = anc[anc]
    return AncestorPlan(tuple(jumps))


def forward_doubling(parents, rest_rot, rest_pos, rotations, offsets=None, plan: AncestorPlan | None = None):
    """Same result as :func:`forward` by pointer doubling: ``ceil(log2(max depth + 1))`` rounds over all joints.

    Each joint starts with its transform relative to its parent's posed frame; a round composes every joint's
    transform with the one of its current ancestor and doubles the ancestor distance. At small batches (tens
    of frames, the training step) the cost is per op, and this needs far fewer ops than one step per depth
    level (4 rounds instead of 13 levels for a depth-12 tree); at large batches the level loop moves less
    memory (each joint is composed once, not once per round).
    """
    _check_batch(parents, rest_rot, rest_pos, rotations, 4, offsets, 3, ("rotations", "offsets"))
    bsz, t, j, _ = rotations.shape
    plan = ancestor_plan(parents) if plan is None else plan
    m_f, p_f = parent_rest(parents, rest_rot, rest_pos)
    inv_f = R.conj(m_f)
    rel = R.mul(inv_f, rest_rot).reshape(-1, 4, 1)  # (N, 4, 1) m_f⁻¹ m_i
    bone = R.rotate(inv_f, rest_pos - p_f).reshape(-1, 3, 1)  # (N, 3, 1) m_f⁻¹ (p_i − p_f)
    rel_c = rel.unbind(1)
    r = rotations.permute(0, 2, 3, 1).reshape(bsz * j, 4, t).unbind(1)  # 4 x (N, T)
    lr = _qmul(rel_c, r)  # m_f⁻¹ m_i r
    if offsets is None:
        lp = tuple(bone[:, k].expand(-1, t) for k in range(3))
    else:
        o = offsets.permute(0, 2, 3, 1).reshape(bsz * j, 3, t).unbind(1)
        lp = tuple(bone[:, k] + v for k, v in enumerate(_qrot(rel_c, o)))  # m_f⁻¹ (p_i − p_f + m_i o)
    ident = rotations.new_tensor([1.0, 0, 0, 0, 0, 0, 0])[:, None].expand(7, t)
    a = torch.cat([torch.stack(lr + lp, 1), ident[None]], 0)  # (N + 1, 7, T); the last row is the identity
    for anc in plan.jumps:
        up = a.index_select(0, anc).unbind(1)  # the ancestor's transform, 7 x (N + 1, T)
        cur = a.unbind(1)
        ur, upos = up[:4], up[4:]
        gr = _qmul(ur, cur[:4])
        gp = tuple(x + y for x, y in zip(upos, _qrot(ur, cur[4:]), strict=True))
        a = torch.stack(gr + gp, 1)
    out = a[: bsz * j].view(bsz, j, 7, t)
    return out[:, :, :4].permute(0, 3, 1, 2), out[:, :, 4:].permute(0, 3, 1, 2)


def inverse_matrices(parents, rest_rot, rest_pos, global_mat, global_pos):
    """Analytic IK (as :func:`inverse`) on rotation matrices: ``m* (B, T, J, 3, 3)`` to local ``r (B, T, J, 3, 3)``
    and offsets ``o (B, T, J, 3)``, with a handful of batched 3x3 products instead of quaternion algebra."""
    bsz, t, j = global_mat.shape[:3]
    m_f, p_f = parent_rest(parents, rest_rot, rest_pos)
    c = R.to_matrix(R.mul(R.conj(rest_rot), m_f))[:, None]  # (B, 1, J, 3, 3) m_i⁻¹ m_f
    bone = R.rotate(R.conj(rest_rot), rest_pos - p_f)[:, None]  # (B, 1, J, 3) m_i⁻¹ (p_i − p_f)
    is_root = (parents < 0)[:, None, :, None]  # (B, 1, J, 1)
    idx = parents.clamp_min(0)[:, None, :, None]  # (B, 1, J, 1)
    gf = global_mat.flatten(-2).gather(2, idx.expand(bsz, t, j, 9))  # (B, T, J, 9) parent's m*
    eye = torch.eye(3, dtype=global_mat.dtype, device=global_mat.device).reshape(9)
    q = c @ torch.where(is_root, eye, gf).view(bsz, t, j, 3, 3).transpose(-1, -2)  # m_i⁻¹ m_f (m*_f)⁻¹
    d_p = global_pos - torch.where(is_root, 0.0, global_pos.gather(2, idx.expand(bsz, t, j, 3)))  # p*_i − p*_f
    return q @ global_mat, (q @ d_p[..., None])[..., 0] - bone


def inverse(parents, rest_rot, rest_pos, global_rot, global_pos):
    """Analytic IK (the paper's Eq. 3): local rotations and elastic offsets from posed globals.

    Args:
        parents, rest_rot, rest_pos: as :func:`forward`.
        global_rot: ``(B, T, J, 4)`` posed global orientations ``m*`` (unit quaternions).
        global_pos: ``(B, T, J, 3)`` posed global positions ``p*``.

    Returns:
        ``(r, o)`` of shapes ``(B, T, J, 4)`` and ``(B, T, J, 3)``. No loop: each joint needs only its parent.
        With ``c = m_i⁻¹ m_f`` (per joint) and ``q = c (m*_f)⁻¹``: ``r = q m*_i`` and
        ``o = q (p*_i − p*_f) − m_i⁻¹ (p_i − p_f)``.
    """
    _check_batch(parents, rest_rot, rest_pos, global_rot, 4, global_pos, 3, ("global_rot", "global_pos"))
    bsz, t, j, _ = global_rot.shape
    m_f, p_f = parent_rest(parents, rest_rot, rest_pos)
    inv_i = R.conj(rest_rot)
    c = R.mul(inv_i, m_f)  # (B, J, 4)
    bone = R.rotate(inv_i, rest_pos - p_f)  # (B, J, 3) m_i⁻¹ (p_i − p_f)
    is_root = (parents < 0)[:, None, :]  # (B, 1, J)
    idx = parents.clamp_min(0)[:, None, :].expand(bsz, t, j)  # (B, T, J)
    g_r = global_rot.unbind(-1)  # 4 x (B, T, J)
    g_p = global_pos.unbind(-1)  # 3 x (B, T, J)
    one, zero = global_rot.new_ones(()), global_rot.new_zeros(())
    gf_r = [torch.where(is_root, one if k == 0 else zero, g.gather(2, idx)) for k, g in enumerate(g_r)]
    gf_r = (gf_r[0], -gf_r[1], -gf_r[2], -gf_r[3])  # (m*_f)⁻¹
    d_p = tuple(g - torch.where(is_root, zero, g.gather(2, idx)) for g in g_p)  # p*_i − p*_f
    q = _qmul(tuple(x[:, None] for x in c.unbind(-1)), gf_r)  # 4 x (B, T, J)
    r = _qmul(q, g_r)
    o = tuple(v - bone[:, None, :, k] for k, v in enumerate(_qrot(q, d_p)))
    return torch.stack(r, -1), torch.stack(o, -1)


def forward_per_joint(parents, rest_rot, rest_pos, rotations, offsets=None):
    """Reference FK with a Python loop over joints on the ``(B, T, J)`` layout (for tests and benchmarks)."""
    _check_batch(parents, rest_rot, rest_pos, rotations, 4, offsets, 3, ("rotations", "offsets"))
    bsz, t, j, _ = rotations.shape
    o = torch.zeros(rotations.shape[:-1] + (3,), dtype=rotations.dtype) if offsets is None else offsets
    m_f, p_f = parent_rest(parents, rest_rot, rest_pos)
    inv_f = R.conj(m_f)
    rel = R.mul(inv_f, rest_rot)
    bone = R.rotate(inv_f, rest_pos - p_f)
    ar = torch.arange(bsz, device=rotations.device)
    gr = rotations.new_empty(bsz, t, j, 4)
    gp = rotations.new_empty(bsz, t, j, 3)
    for i in range(j):
        lr = R.mul(rel[:, None, i], rotations[:, :, i])  # (B, T, 4)
        lp = bone[:, None, i] + R.rotate(rel[:, None, i], o[:, :, i])  # (B, T, 3)
        par = parents[:, i]
        root = (par < 0)[:, None, None]
        pr = gr[ar, :, par.clamp_min(0)]  # (B, T, 4); garbage for roots, masked below
        pp = gp[ar, :, par.clamp_min(0)]
        gr[:, :, i] = torch.where(root, lr, R.mul(pr, lr))
        gp[:, :, i] = torch.where(root, lp, pp + R.rotate(pr, lp))
    return gr, gp

"""Elastic forward kinematics, analytic IK and linear blend skinning in numpy (docs/conventions.md).

This is the reference implementation that readers, curation stages and tests use. The batched,
differentiable torch version lives in ``topocap_model.kinematics`` and is tested against this one.

For joint ``i`` with parent ``f`` (the root takes ``m_f = m*_f = I`` and ``p_f = p*_f = 0``)::

    m*[t,i] = m*[t,f] · m_f⁻¹ · m_i · r[t,i]
    p*[t,i] = p*[t,f] + (m*[t,f] · m_f⁻¹) · ((p_i − p_f) + m_i · o[t,i])
"""

from __future__ import annotations

import numpy as np

from . import kinematics_jit, quat


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joint indices grouped by depth (roots first), for loops whose length is the tree depth."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(len(parents)):
        depth[j] = 0 if parents[j] < 0 else depth[parents[j]] + 1
    return [np.nonzero(depth == d)[0] for d in range(int(depth.max()) + 1 if len(depth) else 0)]


def _parent_rest(parents, rest_rot, rest_pos):
    """Rest global rotation and position of each joint's parent (identity and zero for the root)."""
    par = np.asarray(parents)
    m_f = np.where((par >= 0)[:, None], rest_rot[np.maximum(par, 0)], quat.identity((), rest_rot.dtype))
    p_f = np.where((par >= 0)[:, None], rest_pos[np.maximum(par, 0)], 0)
    return m_f, p_f


def _qmul(a, b):
    """Hamilton product of component-major quaternions (sequences ``w, x, y, z`` of broadcastable arrays)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qrot(q, v):
    """Rotate component-major vectors ``v = (x, y, z)`` by component-major quaternions ``q``: v + w t + u × t,
    t = 2 u × v (u the vector part), the same formula as :func:`mobjaverse.quat.rotate`."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def forward(parents, rest_rot, rest_pos, rotations, offsets=None):
    """Posed global orientations and positions.

    Args:
        parents: ``(J,)`` topologically sorted, ``parents[0] == -1``.
        rest_rot: ``(J, 4)`` rest global orientations ``m``.
        rest_pos: ``(J, 3)`` rest global positions ``p``.
        rotations: ``(..., J, 4)`` local rotations ``r``.
        offsets: ``(..., J, 3)`` elastic offsets ``o`` (zero when None).

    Returns:
        ``(m*, p*)`` of shapes ``(..., J, 4)`` and ``(..., J, 3)``, float64.

    Each joint's transform relative to its parent's posed frame, ``λ = (m_f⁻¹ m_i) r`` and
    ``τ = m_f⁻¹ (p_i − p_f) + (m_f⁻¹ m_i) o``, is computed for all joints and frames at once; only the
    composition with the parent, ``m* = m*_f λ`` and ``p* = p*_f + m*_f τ``, runs per depth level. The
    arrays are component-major and joint-major (``(4, J, N)``), so that every product is a handful of
    elementwise operations on contiguous rows and gathering the parents of a level is a contiguous copy.
    With numba installed the composition runs compiled (:mod:`mobjaverse.kinematics_jit`), with the same
    operations in the same order, so the result is bit-identical either way.
    """
    rest_rot = np.asarray(rest_rot, dtype=np.float64)
    rest_pos = np.asarray(rest_pos, dtype=np.float64)
    r_in = np.asarray(rotations)
    lead, j = r_in.shape[:-2], r_in.shape[-2]
    par = np.asarray(parents)
    m_f, p_f = _parent_rest(par, rest_rot, rest_pos)
    c = quat.mul(quat.conj(m_f), rest_rot).T[:, :, None]  # (4, J, 1): the rest frame of i seen from its parent's
    bone = quat.rotate(quat.conj(m_f), rest_pos - p_f).T[:, :, None]  # (3, J, 1)
    sorted_tree = j > 0 and bool(np.all(par < np.arange(j)))  # every parent before its child (roots are -1)
    if sorted_tree and kinematics_jit.kernel() is not None:  # the same operations, compiled: bit-identical
        # the clip's own float32 arrays go in as they are: the kernel widens each value exactly, as astype would
        off = None if offsets is None else np.asarray(offsets).reshape(-1, j, 3)
        gq, gp = kinematics_jit.compose(par, c[:, :, 0], bone[:, :, 0], r_in.reshape(-1, j, 4), off)
        return gq.transpose(2, 1, 0).reshape(lead + (j, 4)), gp.transpose(2, 1, 0).reshape(lead + (j, 3))
    r = r_in.astype(np.float64, copy=False)
    rc = r.reshape(-1, j, 4).transpose(2, 1, 0)  # (4, J, N) view
    lam = np.array(_qmul(c, rc))  # (4, J, N)
    if offsets is None:
        tau = np.broadcast_to(bone, (3, j, rc.shape[2])).copy()
    else:
        oc = np.asarray(offsets, dtype=np.float64).reshape(-1, j, 3).transpose(2, 1, 0)
        tau = np.array(_qrot(c, oc)) + bone  # (3, J, N)
    gq = np.empty_like(lam)
    gp = np.empty_like(tau)
    for level in depth_levels(par):
        f = par[level]
        root = f < 0
        if root.any():
            gq[:, level[root]], gp[:, level[root]] = lam[:, level[root]], tau[:, level[root]]
            if root.all():
                continue
            level, f = level[~root], f[~root]
        qf = gq[:, f]
        gq[:, level] = _qmul(qf, lam[:, level])
        gp[:, level] = gp[:, f] + _qrot(qf, tau[:, level])
    m_star = gq.transpose(2, 1, 0).reshape(lead + (j, 4))
    p_star = gp.transpose(2, 1, 0).reshape(lead + (j, 3))
    return m_star, p_star


def inverse(parents, rest_rot, rest_pos, global_rot, global_pos):
    """Analytic IK (the paper's Eq. 3): local rotations and elastic offsets from posed globals.

    Shapes as :func:`forward`, reversed. Returns ``(r, o)`` in float64.
    """
    rest_rot = np.asarray(rest_rot, dtype=np.float64)
    rest_pos = np.asarray(rest_pos, dtype=np.float64)
    g_r = np.asarray(global_rot, dtype=np.float64)
    g_p = np.asarray(global_pos, dtype=np.float64)
    par = np.asarray(parents)
    m_f, p_f = _parent_rest(par, rest_rot, rest_pos)
    is_root = par < 0
    pidx = np.maximum(par, 0)
    gf_r = np.where(is_root[:, None], quat.identity((), np.float64), g_r[..., pidx, :])
    gf_p = np.where(is_root[:, None], 0.0, g_p[..., pidx, :])
    a = quat.mul(m_f, quat.conj(gf_r))  # m_f (m*_f)⁻¹
    r = quat.mul(quat.conj(rest_rot), quat.mul(a, g_r))
    o = quat.rotate(quat.conj(rest_rot), quat.rotate(a, g_p - gf_p) - (rest_pos - p_f))
    return r, o


def inverse_matrices(parents, rest_rot, rest_pos, world) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inverse` from posed world matrices ``(..., J, 4, 4)`` (scale and shear dropped), as readers have them.

    Readers evaluate a file's own transforms to joint world matrices and call this, so FK of the result
    reproduces the file's joint world positions exactly. Returns ``(r, o)`` like :func:`inverse`.
    """
    pos, rot, _ = quat.decompose_matrix(world)
    return inverse(parents, rest_rot, rest_pos, rot, pos)


def skinning_matrices(rest_rot, rest_pos, global_rot, global_pos) -> np.ndarray:
    """``G*[t,i] · G_i⁻¹`` as ``(..., J, 4, 4)``."""
    g = quat.compose_matrix(global_pos, global_rot)
    rest = quat.compose_matrix(rest_pos, rest_rot)
    return g @ np.linalg.inv(rest)


def linear_blend_skin(vertices, joint_indices, joint_weights, skin_mats) -> np.ndarray:
    """Deform ``vertices (N, 3)`` by LBS.

    Args:
        joint_indices: ``(N, K)`` joint of each influence.
        joint_weights: ``(N, K)`` weights (normalised here where their sum is non-zero).
        skin_mats: ``(J, 4, 4)`` from :func:`skinning_matrices` for one frame.
    """
    w = np.asarray(joint_weights, dtype=np.float64)
    s = w.sum(-1, keepdims=True)
    w = np.where(s > 0, w / np.where(s > 0, s, 1), 0)
    v = np.concatenate([np.asarray(vertices, np.float64), np.ones((len(vertices), 1))], axis=-1)
    mats = np.einsum("nk,nkab->nab", w, skin_mats[np.asarray(joint_indices)])
    out = np.einsum("nab,nb->na", mats, v)[:, :3]
    unskinned = s[:, 0] <= 0
    out[unskinned] = vertices[unskinned]
    return out

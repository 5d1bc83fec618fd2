"""Quaternion maths and the reference elastic FK / analytic IK, in float64 (docs/conventions.md)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mobjaverse import kinematics, quat, synthetic

RNG = np.random.default_rng(1234)


def _random_quats(n: int) -> np.ndarray:
    return quat.normalize(RNG.normal(size=(n, 4)))


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> None:
    np.testing.assert_allclose(quat.canonical(a), quat.canonical(b), atol=tol)


def _axis_matrix(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(angle.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., k, j] = s
    m[..., j, k] = -s
    return m


def test_matrix_round_trips_in_float64():
    q = _random_quats(1000)
    m = quat.to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    back = quat.from_matrix(m)
    assert np.all(back[:, 0] >= 0)
    _same_rotation(back, q)
    np.testing.assert_allclose(quat.to_matrix(back), m, atol=1e-12)


def test_from_matrix_near_180_degrees():
    axes = np.concatenate([np.eye(3), RNG.normal(size=(50, 3))])
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    for angle in (np.pi, np.pi - 1e-7, np.pi - 1e-4, np.pi + 1e-6):
        q = quat.from_axis_angle(axes, np.full(len(axes), angle))
        back = quat.from_matrix(quat.to_matrix(q))
        assert np.max(quat.angle_between(back, q)) < 1e-7, angle
        np.testing.assert_allclose(np.linalg.norm(back, axis=-1), 1.0, atol=1e-12)


def test_product_rotation_and_inverse_match_matrices():
    a, b = _random_quats(200), _random_quats(200)
    v = RNG.normal(size=(200, 3))
    np.testing.assert_allclose(quat.to_matrix(quat.mul(a, b)), quat.to_matrix(a) @ quat.to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(quat.rotate(a, v), np.einsum("nij,nj->ni", quat.to_matrix(a), v), atol=1e-12)
    _same_rotation(quat.mul(a, quat.conj(a)), quat.identity((200,), np.float64))
    np.testing.assert_allclose(quat.from_xyzw(quat.to_xyzw(a)), a)
    assert quat.to_xyzw(np.array([1.0, 2, 3, 4])).tolist() == [2, 3, 4, 1]
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        quat.mul(a[:, :3], b)


@pytest.mark.parametrize("order", ["".join(p) for p in itertools.permutations("XYZ")] + ["ZXZ", "XYX"])
def test_from_euler_orders(order):
    ang = RNG.uniform(-180, 180, size=(100, 3))
    q = quat.from_euler(ang, order)
    rad = np.deg2rad(ang)
    r0, r1, r2 = (_axis_matrix(order[k], rad[:, k]) for k in range(3))
    expected = r0 @ r1 @ r2
    np.testing.assert_allclose(quat.to_matrix(q), expected, atol=1e-12)
    np.testing.assert_allclose(quat.from_euler(rad, order, degrees=False), q, atol=1e-12)


def test_from_euler_rejects_bad_orders():
    with pytest.raises(ValueError, match="Euler order"):
        quat.from_euler(np.zeros(3), "XW")


def test_slerp_endpoints_midpoint_and_short_arc():
    a, b = _random_quats(100), _random_quats(100)
    _same_rotation(quat.slerp(a, b, 0.0), a)
    _same_rotation(quat.slerp(a, b, 1.0), b)
    mid = quat.slerp(a, b, 0.5)
    full = quat.angle_between(a, b)
    np.testing.assert_allclose(quat.angle_between(a, mid), full / 2, atol=1e-9)
    np.testing.assert_allclose(quat.angle_between(mid, b), full / 2, atol=1e-9)
    # -b is the same rotation: slerp takes the short arc either way
    _same_rotation(quat.slerp(a, -b, 0.5), mid)
    t = np.linspace(0, 1, 100)
    np.testing.assert_allclose(quat.angle_between(a, quat.slerp(a, b, t)), t * full, atol=1e-9)
    _same_rotation(quat.slerp(a, a, 0.3), a)  # the sin(theta) ~ 0 branch


def test_compose_decompose_round_trip():
    t, q, s = RNG.normal(size=(20, 3)), _random_quats(20), RNG.uniform(0.5, 2.0, size=(20, 3))
    t2, q2, s2 = quat.decompose_matrix(quat.compose_matrix(t, q, s))
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(s2, s, atol=1e-12)
    _same_rotation(q2, q, 1e-10)


def _skeleton64(j: int, seed: int):
    sk = synthetic.random_skeleton(j, np.random.default_rng(seed))
    # renormalise in float64: float32 unit quaternions are unit only to ~1e-7
    return sk.parents, quat.normalize(sk.rest_rotations.astype(np.float64)), sk.rest_positions.astype(np.float64)


@pytest.mark.parametrize("j", [1, 2, 17, 64])
def test_ik_of_fk_recovers_the_local_pose(j):
    par, m, p = _skeleton64(j, j)
    r = quat.normalize(RNG.normal(size=(8, j, 4)))
    o = RNG.normal(scale=0.05, size=(8, j, 3))
    gr, gp = kinematics.forward(par, m, p, r, o)
    r2, o2 = kinematics.inverse(par, m, p, gr, gp)
    _same_rotation(r2, r, 1e-10)
    np.testing.assert_allclose(o2, o, atol=1e-10)


@pytest.mark.parametrize("j", [2, 33])
def test_fk_of_ik_recovers_the_globals(j):
    par, m, p = _skeleton64(j, 100 + j)
    gr = quat.normalize(RNG.normal(size=(5, j, 4)))
    gp = RNG.normal(size=(5, j, 3))
    r, o = kinematics.inverse(par, m, p, gr, gp)
    gr2, gp2 = kinematics.forward(par, m, p, r, o)
    _same_rotation(gr2, gr, 1e-10)
    np.testing.assert_allclose(gp2, gp, atol=1e-10)


def test_rest_pose_gives_rest_and_identity_skinning():
    par, m, p = _skeleton64(20, 7)
    gr, gp = kinematics.forward(par, m, p, quat.identity((3, 20), np.float64))
    _same_rotation(gr, np.broadcast_to(m, gr.shape), 1e-12)
    np.testing.assert_allclose(gp, np.broadcast_to(p, gp.shape), atol=1e-12)
    mats = kinematics.skinning_matrices(m, p, gr[0], gp[0])
    np.testing.assert_allclose(mats, np.broadcast_to(np.eye(4), mats.shape), atol=1e-12)
    verts = RNG.normal(size=(10, 3))
    idx = RNG.integers(0, 20, size=(10, 2))
    np.testing.assert_allclose(kinematics.linear_blend_skin(verts, idx, np.ones((10, 2)), mats), verts, atol=1e-12)


def test_fk_moves_children_with_their_parent():
    # a chain along +x: turning the root 90 degrees about z puts the tip on +y
    par = np.array([-1, 0, 1])
    m = quat.identity((3,), np.float64)
    p = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    r = quat.identity((3,), np.float64)
    r[0] = quat.from_axis_angle(np.array([0, 0, 1.0]), np.pi / 2)
    _, gp = kinematics.forward(par, m, p, r)
    np.testing.assert_allclose(gp, [[0, 0, 0], [0, 1, 0], [0, 2, 0]], atol=1e-12)
    # an elastic offset on joint 1 stretches the bone and carries the tip along
    o = np.zeros((3, 3))
    o[1] = [0.5, 0, 0]
    _, gp = kinematics.forward(par, m, p, quat.identity((3,), np.float64), o)
    np.testing.assert_allclose(gp, [[0, 0, 0], [1.5, 0, 0], [2.5, 0, 0]], atol=1e-12)


def test_max_angle_between_is_the_largest_angle():
    rng = np.random.default_rng(5)
    a = quat.normalize(rng.normal(size=(50, 7, 4)))
    b = quat.normalize(rng.normal(size=(1, 7, 4)))
    full = quat.angle_between(a, b)
    assert abs(quat.max_angle_between(a, b) - full.max()) <= 1e-12
    assert quat.max_angle_between(a[:1], a[:1]) < 1e-6  # the same rotations: no turn
    assert quat.max_angle_between(a[:0], b) == 0.0

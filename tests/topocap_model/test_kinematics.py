import numpy as np
import pytest
import torch

from mobjaverse import kinematics as ref
from topocap_model import kinematics as K
from topocap_model import rotations as R

from .helpers import batch_from_clips, make_clips

torch.set_num_threads(1)


def _unit(batch):
    """float64 batch with exactly unit quaternions (float32 storage is only unit to ~1e-7)."""
    out = {k: (v.double() if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in batch.items()}
    out["rotations"] = R.normalize(out["rotations"])
    out["rest_rotations"] = R.normalize(out["rest_rotations"])
    return out


@pytest.fixture
def batch():
    return _unit(batch_from_clips(make_clips(3, joints=(5, 11, 8), frames=9)))


def _args(b):
    return b["parents"], b["rest_rotations"], b["rest_positions"]


def test_forward_matches_reference_fk_per_sample(batch):
    clips = make_clips(3, joints=(5, 11, 8), frames=9)
    gr, gp = K.forward(*_args(batch), batch["rotations"], batch["offsets"])
    for i, c in enumerate(clips):
        n = c.skeleton.num_joints
        s = c.skeleton
        wr, wp = ref.forward(
            s.parents,
            batch["rest_rotations"][i, :n].numpy(),
            s.rest_positions,
            batch["rotations"][i, :, :n].numpy(),
            c.motion.offsets,
        )
        np.testing.assert_allclose(gp[i, :, :n].numpy(), wp, atol=1e-12)
        np.testing.assert_allclose(np.abs((gr[i, :, :n].numpy() * wr).sum(-1)), 1.0, atol=1e-12)


def test_per_joint_loop_agrees(batch):
    a = K.forward(*_args(batch), batch["rotations"], batch["offsets"])
    b = K.forward_per_joint(*_args(batch), batch["rotations"], batch["offsets"])
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0)


def test_ik_of_fk_round_trip_float64(batch):
    gr, gp = K.forward(*_args(batch), batch["rotations"], batch["offsets"])
    r, o = K.inverse(*_args(batch), gr, gp)
    real = batch["joint_mask"][:, None, :]
    dot = (r * batch["rotations"]).sum(-1).abs()
    assert torch.all((dot - 1).abs()[real.expand_as(dot)] < 1e-12)
    err = (o - batch["offsets"]).abs().amax(-1)
    assert err[real.expand_as(err)].max() < 1e-12


def test_fk_of_ik_round_trip_float64(batch):
    gen = torch.Generator().manual_seed(0)
    g_r = R.normalize(torch.randn(batch["rotations"].shape, generator=gen, dtype=torch.float64))
    g_p = torch.randn(batch["offsets"].shape, generator=gen, dtype=torch.float64)
    r, o = K.inverse(*_args(batch), g_r, g_p)
    fr, fp = K.forward(*_args(batch), r, o)
    assert (fp - g_p).abs().max() < 1e-12
    assert ((fr * g_r).sum(-1).abs() - 1).abs().max() < 1e-12


def test_float32_and_no_offsets():
    b = batch_from_clips(make_clips(2, joints=(6, 4), frames=5))
    gr, gp = K.forward(*_args(b), b["rotations"])
    assert gr.dtype == torch.float32 and gp.shape == (2, 5, 6, 3)
    c = make_clips(2, joints=(6, 4), frames=5)[0]
    s = c.skeleton
    wp = ref.forward(s.parents, s.rest_rotations, s.rest_positions, c.motion.rotations)[1]
    np.testing.assert_allclose(gp[0].numpy(), wp, atol=1e-5)


def test_gradients_finite(batch):
    rot = batch["rotations"].clone().requires_grad_(True)
    off = batch["offsets"].clone().requires_grad_(True)
    rest = batch["rest_positions"].clone().requires_grad_(True)
    gr, gp = K.forward(batch["parents"], batch["rest_rotations"], rest, rot, off)
    r, o = K.inverse(batch["parents"], batch["rest_rotations"], rest, gr, gp)
    (gp.square().sum() + gr[..., 1:].sum() + o.sum() + r[..., 2].sum()).backward()
    for t in (rot, off, rest):
        assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    assert torch.autograd.gradcheck(
        lambda x: K.forward(
            batch["parents"][:1, :5],
            batch["rest_rotations"][:1, :5],
            batch["rest_positions"][:1, :5],
            R.normalize(x),
            batch["offsets"][:1, :2, :5],
        )[1],
        (batch["rotations"][:1, :2, :5].clone().requires_grad_(True),),
    )


def test_padding_is_finite_and_isolated():
    b = batch_from_clips(make_clips(2, joints=(3, 7), frames=4))
    gr, gp = K.forward(*_args(b), b["rotations"], b["offsets"])
    assert torch.isfinite(gr).all() and torch.isfinite(gp).all()
    b2 = {k: (v.clone() if torch.is_tensor(v) else v) for k, v in b.items()}
    b2["offsets"][0, :, 3:] = 5.0  # padded joints of the 3-joint sample
    gp2 = K.forward(*_args(b2), b2["rotations"], b2["offsets"])[1]
    torch.testing.assert_close(gp2[:, :, :3], gp[:, :, :3])
    torch.testing.assert_close(gp2[1], gp[1])


def test_level_plan_loop_length_is_depth():
    par = torch.tensor([[-1, 0, 1, 2, 3, 0, 5, -1], [-1, 0, 0, 0, 0, 0, 0, 0]])
    plan = K.level_plan(par)
    assert plan.num_levels == 5  # depth 4 in sample 0
    assert K.joint_depths(par).tolist() == [[0, 1, 2, 3, 4, 1, 2, 0], [0, 1, 1, 1, 1, 1, 1, 1]]


def test_bad_input_raises():
    with pytest.raises(ValueError, match="topologically"):
        K.joint_depths(torch.tensor([[-1, 2, 0]]))
    b = batch_from_clips(make_clips(1, joints=(4,), frames=3))
    with pytest.raises(ValueError, match="rotations"):
        K.forward(*_args(b), b["rotations"][..., :3])


def test_rotation_conversions_round_trip():
    gen = torch.Generator().manual_seed(1)
    q = R.normalize(torch.randn(500, 4, generator=gen, dtype=torch.float64))
    q = torch.cat([q, torch.tensor([[0.0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]], dtype=torch.float64)])
    q = torch.where(q[:, :1] < 0, -q, q)
    m = R.to_matrix(q)
    torch.testing.assert_close(m @ m.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(len(q), 3, 3))
    back = R.from_matrix(m)
    assert ((back * q).sum(-1).abs() - 1).abs().max() < 1e-12
    d6 = R.quat_to_6d(q)
    torch.testing.assert_close(d6[:, :3], m[:, :, 0])  # first column
    torch.testing.assert_close(d6[:, 3:], m[:, :, 1])  # second column
    assert ((R.quat_from_6d(d6) * q).sum(-1).abs() - 1).abs().max() < 1e-12
    v = torch.randn(500 + 4, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(R.rotate(q, v), (m @ v[..., None])[..., 0])
    a, b = q[:10], q[10:20]
    torch.testing.assert_close(R.to_matrix(R.mul(a, b)), R.to_matrix(a) @ R.to_matrix(b))


def test_geodesic_known_values():
    ident = R.identity((1,), torch.float64)
    half = torch.tensor([[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]], dtype=torch.float64)  # 90 deg about x
    assert abs(float(R.geodesic(ident, half)) - np.pi / 2) < 1e-9
    assert float(R.geodesic(ident, -ident)) < 1e-3


@pytest.mark.slow
def test_compiled_level_step_agrees(batch):
    """torch.compile of the level step (tens of seconds to compile the first time)."""
    b32 = {k: (v.float() if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in batch.items()}
    a = K.forward(*_args(b32), b32["rotations"], b32["offsets"])
    c = K.forward(*_args(b32), b32["rotations"], b32["offsets"], compile=True)
    for x, y in zip(a, c, strict=True):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-5)


def test_doubling_fk_matches_level_fk_and_reference(batch):
    a = K.forward(*_args(batch), batch["rotations"], batch["offsets"])
    b = K.forward_doubling(*_args(batch), batch["rotations"], batch["offsets"])
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0)
    par, rr, rp = _args(batch)
    c = K.forward_doubling(par, rr.float(), rp.float(), batch["rotations"].float(), None)  # float32, no offsets
    d = K.forward(par, rr.float(), rp.float(), batch["rotations"].float(), None)
    assert c[0].dtype == torch.float32
    torch.testing.assert_close(c[1], d[1], atol=1e-5, rtol=0)
    depth = int(K.joint_depths(batch["parents"]).max())
    assert len(K.ancestor_plan(batch["parents"]).jumps) == depth.bit_length()  # ceil(log2(depth + 1))


def test_doubling_fk_on_a_deep_chain_and_gradients():
    j = 13  # a chain: depth 12, 4 doubling rounds instead of 13 levels
    parents = torch.arange(-1, j - 1)[None]
    gen = torch.Generator().manual_seed(1)
    rr = R.normalize(torch.randn(1, j, 4, generator=gen, dtype=torch.float64))
    rp = torch.randn(1, j, 3, generator=gen, dtype=torch.float64)
    r = R.normalize(torch.randn(1, 5, j, 4, generator=gen, dtype=torch.float64)).requires_grad_()
    o = torch.randn(1, 5, j, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert len(K.ancestor_plan(parents).jumps) == 4
    ref_r, ref_p = K.forward_per_joint(parents, rr, rp, r, o)
    got_r, got_p = K.forward_doubling(parents, rr, rp, r, o)
    torch.testing.assert_close(got_p, ref_p, atol=1e-12, rtol=0)
    torch.testing.assert_close(got_r, ref_r, atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(lambda a, b: K.forward_doubling(parents, rr, rp, a, b)[1], (r, o))


def test_matrix_ik_matches_quaternion_ik(batch):
    gen = torch.Generator().manual_seed(2)
    g_r = R.normalize(torch.randn(batch["rotations"].shape, generator=gen, dtype=torch.float64))
    g_p = torch.randn(batch["offsets"].shape, generator=gen, dtype=torch.float64)
    r, o = K.inverse(*_args(batch), g_r, g_p)
    rm, om = K.inverse_matrices(*_args(batch), R.to_matrix(g_r), g_p)
    torch.testing.assert_close(rm, R.to_matrix(r), atol=1e-12, rtol=0)
    torch.testing.assert_close(om, o, atol=1e-12, rtol=0)

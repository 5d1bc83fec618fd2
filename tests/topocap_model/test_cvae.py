import pytest
import torch

from topocap_model import rotations as R
from topocap_model.cvae import GraphCVAE, cvae_smoke
from topocap_model.losses import cvae_loss
from topocap_model.structure import structural_features

torch.set_num_threads(1)

ABLATIONS = [dict(), dict(global_first=False), dict(temporal_attention=False), dict(velocity_loss=False)]


@pytest.mark.parametrize("kw", ABLATIONS, ids=["full", "local", "no_temporal", "no_velocity"])
def test_smoke_forward_backward(batch, kw):
    torch.manual_seed(0)
    cfg = cvae_smoke(**kw)
    model = GraphCVAE(cfg)
    out = model(batch)
    b, t, j = batch["rotations"].shape[:3]
    assert out["z"].shape == (b, t, cfg.num_latents, cfg.latent_dim)
    assert out["global_pos"].shape == (b, t, j, 3) and out["global_rot"].shape == (b, t, j, 4)
    assert out["local_rot"].shape == (b, t, j, 4) and out["offsets_m"].shape == (b, t, j, 3)
    for k in ("global_pos", "global_rot", "local_rot", "local_off", "mu", "logvar"):
        assert torch.isfinite(out[k]).all(), k
    loss, parts = cvae_loss(out, batch, cfg)
    assert torch.isfinite(loss) and set(parts) >= {"pos", "rot", "quat", "vel", "acc", "kl"}
    # two steps so that gradients reach past the zero-initialised head
    opt = torch.optim.SGD(model.parameters(), lr=1e-2)
    for _ in range(2):
        opt.zero_grad()
        loss, _ = cvae_loss(model(batch), batch, cfg)
        loss.backward()
        opt.step()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert all(torch.isfinite(g).all() for g in grads)
    assert model.joint_in.weight.grad.abs().sum() > 0  # the encoder is trained


@pytest.mark.parametrize("kw", ABLATIONS[:3], ids=["full", "local", "no_temporal"])
def test_padding_does_not_change_real_outputs(batch, kw):
    torch.manual_seed(0)
    model = GraphCVAE(cvae_smoke(**kw)).eval()
    with torch.no_grad():  # make the heads non-zero so that outputs depend on everything
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        ref = model(batch, sample=False)
        garbage = {k: (v.clone() if torch.is_tensor(v) else v) for k, v in batch.items()}
        pad_j = ~batch["joint_mask"]  # (B, J)
        pad_t = ~batch["frame_mask"]  # (B, T)
        g = torch.Generator().manual_seed(3)
        noise_r = R.normalize(torch.randn(garbage["rotations"].shape, generator=g))
        noise_o = torch.randn(garbage["offsets"].shape, generator=g)
        pad = pad_j[:, None, :] | pad_t[:, :, None]  # (B, T, J)
        garbage["rotations"] = torch.where(pad[..., None], noise_r, garbage["rotations"])
        garbage["offsets"] = torch.where(pad[..., None], noise_o, garbage["offsets"])
        garbage["rest_positions"] = torch.where(
            pad_j[..., None], torch.randn(pad_j.shape + (3,), generator=g), garbage["rest_positions"]
        )
        noise_q = R.normalize(torch.randn(pad_j.shape + (4,), generator=g))
        garbage["rest_rotations"] = torch.where(pad_j[..., None], noise_q, garbage["rest_rotations"])
        out = model(garbage, sample=False)
    real = batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None, :]  # (B, T, J)
    for k in ("global_pos", "global_rot", "local_rot", "local_off"):
        assert torch.allclose(out[k][real], ref[k][real], atol=1e-5), k
    assert torch.allclose(out["mu"][batch["frame_mask"]], ref["mu"][batch["frame_mask"]], atol=1e-5)
    assert not torch.allclose(out["global_pos"][~real], ref["global_pos"][~real])  # padding did change


def test_structure_is_independent_of_joint_order():
    # the same tree in two joint orders: root 0 with a chain of 2 and a leaf
    a = torch.tensor([[-1, 0, 1, 0]])
    b = torch.tensor([[-1, 0, 0, 2]])  # leaf first, then the chain
    fa = structural_features(a, torch.ones(1, 4, dtype=torch.bool))
    fb = structural_features(b, torch.ones(1, 4, dtype=torch.bool))

    def key(f):
        names = ("depth", "degree", "size", "height", "leaf")
        return sorted(zip(*(f[k][0].tolist() for k in names), strict=True))

    assert key(fa) == key(fb)
    assert fa["size"][0].tolist() == [4, 2, 1, 1] and fa["height"][0].tolist() == [2, 1, 0, 0]
    assert fa["degree"][0].tolist() == [2, 1, 0, 0]


def test_scale_invariance_of_normalisation(batch):
    """A rig scaled by 3 (rest and offsets) gives the same normalised outputs and 3x the offsets in metres."""
    torch.manual_seed(0)
    model = GraphCVAE(cvae_smoke()).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        big = dict(batch, rest_positions=batch["rest_positions"] * 3, offsets=batch["offsets"] * 3)
        a, b = model(batch, sample=False), model(big, sample=False)
    real = batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None, :]
    assert torch.allclose(a["global_pos"][real], b["global_pos"][real], atol=1e-4)
    assert torch.allclose(a["offsets_m"][real] * 3, b["offsets_m"][real], atol=1e-4)


def test_matrix_loss_terms_equal_the_quaternion_definitions(batch):
    """rot (matrix MSE) and quat (1 - <q, q̂>²) come from one trace; check them against their definitions."""
    from topocap_model.losses import _masked_mean, targets

    torch.manual_seed(0)
    cfg = cvae_smoke()
    model = GraphCVAE(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        out = model(batch)
        _, parts = cvae_loss(out, batch, cfg)
        tgt = targets(batch, out)
    valid = batch["frame_mask"][:, :, None] & batch["joint_mask"][:, None, :]
    rot = (R.to_matrix(out["global_rot"]) - R.to_matrix(tgt["global_rot"])).square().sum((-1, -2))
    cos = (R.normalize(out["global_rot"]) * tgt["global_rot"]).sum(-1)
    assert parts["rot"] == pytest.approx(float(_masked_mean(rot, valid)), rel=1e-4)
    assert parts["quat"] == pytest.approx(float(_masked_mean(1 - cos.square(), valid)), rel=1e-4)
    assert parts["rot"] > 0.01  # a perturbed model does not reconstruct


def test_decoder_quaternions_are_computed_on_demand(batch):
    model = GraphCVAE(cvae_smoke()).eval()
    with torch.no_grad():
        out = model(batch, sample=False)
    assert "local_rot" in out and not dict.__contains__(out, "local_rot")  # not computed yet
    q = out["local_rot"]
    assert dict.__contains__(out, "local_rot") and out.get("local_rot") is q
    torch.testing.assert_close(R.to_matrix(q), out["local_mat"], atol=1e-5, rtol=0)
    assert out.get("nothing") is None and "nothing" not in out
    with pytest.raises(KeyError):
        out["nothing"]


@pytest.mark.parametrize("world_inputs", [False, True])
def test_the_encoder_reads_a_given_motion_input_in_place_of_the_batchs(batch, world_inputs):
    torch.manual_seed(0)
    model = GraphCVAE(cvae_smoke(world_inputs=world_inputs)).eval()
    own = model.motion_inputs(batch)
    assert own.shape == (*batch["rotations"].shape[:3], 9)
    mu, logvar = model.encode(batch)
    mu2, logvar2 = model.encode(batch, motion=own)
    assert torch.equal(mu, mu2) and torch.equal(logvar, logvar2)
    other = dict(batch, rotations=torch.randn_like(batch["rotations"]))
    assert not torch.allclose(model.encode(batch, motion=model.motion_inputs(other))[0], mu)

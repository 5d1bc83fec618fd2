"""The compiled training step keeps the maths: padding joints to a bucket changes neither the loss nor any
gradient, the step's noise is the eager step's, and (slow) the compiled graph gives the eager loss and gradients."""

import pytest
import torch

from topocap_model.compiled_step import CompiledCVAEStep, bucket_size, pad_joints
from topocap_model.cvae import cvae_smoke

from .helpers import loss_and_grads, perturbed_model

torch.set_num_threads(1)


def _model(**kw):
    cfg = cvae_smoke(**kw)
    return perturbed_model(cfg), cfg


_eager = loss_and_grads


def _assert_same(a, b):
    loss, parts, grads = a
    ref_loss, ref_parts, ref_grads = b
    torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-6)
    assert parts.keys() == ref_parts.keys()
    for k in parts:
        assert parts[k] == pytest.approx(ref_parts[k], rel=1e-4, abs=1e-7), k
    for g, r in zip(grads, ref_grads, strict=True):
        assert (g is None) == (r is None)
        if g is not None:
            torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6)


def test_bucket_size():
    assert [bucket_size(j, 8) for j in (1, 8, 9, 16, 17)] == [8, 8, 16, 16, 24]
    assert bucket_size(13, 1) == 13


def test_padded_joints_are_inert(batch):
    padded = pad_joints(batch, 16)
    assert padded["parents"].shape == (3, 16) and padded["rotations"].shape == (3, 10, 16, 4)
    assert not padded["joint_mask"][:, 9:].any() and (padded["parents"][:, 9:] == -1).all()
    assert padded["neighbour_mask"][:, 9:, :].sum() == 3 * 7 and padded["neighbour_mask"][:, 12, 12].all()
    assert torch.equal(padded["rotations"][:, :, 9:], torch.tensor([1.0, 0, 0, 0]).expand(3, 10, 7, 4))
    assert pad_joints(batch, 9) is batch
    with pytest.raises(ValueError, match="pad 9 joints down"):
        pad_joints(batch, 8)


@pytest.mark.parametrize(
    "kw", [dict(), dict(global_first=False), dict(root_head=True, world_inputs=True)], ids=["full", "local", "recipe"]
)
def test_padding_to_a_bucket_keeps_loss_and_gradients(batch, kw):
    model, cfg = _model(**kw)
    _assert_same(_eager(model, pad_joints(batch, 16), cfg), _eager(model, batch, cfg))


@pytest.mark.slow  # dynamo tracing: about 30 s
def test_step_with_eager_backend_matches_the_eager_step(batch):
    """The step's own path (padding, noise drawn outside, tensor loss parts) through dynamo's eager backend."""
    model, cfg = _model(root_head=True, world_inputs=True)
    step = CompiledCVAEStep(joint_bucket=8, backend="eager")
    torch.manual_seed(5)
    loss, parts = step(model, batch, cfg)
    grads = torch.autograd.grad(loss, list(model.parameters()), allow_unused=True)
    _assert_same((loss, parts, grads), _eager(model, batch, cfg))
    assert list(step.shapes) == [(3, 10, 16)]


def test_math_attention_equals_sdpa():
    """The compiled path's explicit attention gives SDPA's output and gradients (float bias and boolean mask)."""
    import torch.nn.functional as F

    from topocap_model.attention import _math_attention, prepare_mask

    torch.manual_seed(0)
    q, k, v = (torch.randn(6, 2, 5, 8, requires_grad=True) for _ in range(3))
    mask = torch.rand(6, 5, 7 - 2) > 0.3
    mask[..., 0] = True
    for bias in (prepare_mask(mask, 6).bias, mask[:, None]):
        out = _math_attention(q, k, v, bias, 0.0)
        ref = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)
        g = torch.autograd.grad(out.square().sum(), (q, k, v))
        r = torch.autograd.grad(ref.square().sum(), (q, k, v))
        for a, b in zip(g, r, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_the_compiled_step_is_a_cvae_config_option(tmp_path):
    """``model.compile: true`` (not a training option of every model) gives the CVAE's compiled step, with the
    config's joint bucket; the flow model has none and refuses the key."""
    from topocap_model import registry
    from topocap_model.train import load_config

    spec = registry.get("cvae")
    mcfg, _ = load_config(None, "cvae", ["model.compile=true", "model.compile_joint_bucket=4"])
    step = spec.compiled_step(mcfg, tmp_path)
    assert isinstance(step, CompiledCVAEStep) and step.joint_bucket == 4
    assert spec.compiled_step(load_config(None, "cvae")[0], tmp_path) is None
    with pytest.raises(ValueError, match="compile"):
        load_config(None, "cvae", ["train.compile=true"])
    with pytest.raises(ValueError, match="unknown model keys"):
        load_config(None, "flow", ["model.compile=true"])

import torch

from topocap_model.attention import Attention

torch.set_num_threads(1)


def test_fully_masked_rows_give_zero_not_nan():
    torch.manual_seed(0)
    attn = Attention(8, 2)
    x = torch.randn(2, 3, 8, requires_grad=True)
    mask = torch.ones(2, 3, 3, dtype=torch.bool)
    mask[0, 1] = False  # query 1 of sample 0 may attend to nothing
    out = attn(x, mask=mask)
    assert torch.isfinite(out).all() and torch.all(out[0, 1] == 0)
    out.sum().backward()
    assert torch.isfinite(x.grad).all()


def test_cross_attention_ignores_masked_keys():
    torch.manual_seed(0)
    attn = Attention(8, 2, context_dim=4)
    x, ctx = torch.randn(1, 2, 8), torch.randn(1, 5, 4)
    mask = torch.tensor([[[True, True, False, False, False]]])  # (1, 1, K) broadcast over queries
    a = attn(x, ctx, mask)
    ctx2 = ctx.clone()
    ctx2[:, 2:] = 100.0
    torch.testing.assert_close(attn(x, ctx2, mask), a)
    torch.testing.assert_close(attn(x, ctx[:, :2]), a)  # same as dropping the masked keys


def test_prepared_mask_gives_the_boolean_mask_result_and_gradients():
    from topocap_model.attention import prepare_mask

    torch.manual_seed(1)
    attn = Attention(8, 2, context_dim=6)
    x, ctx = torch.randn(3, 4, 8, requires_grad=True), torch.randn(3, 5, 6, requires_grad=True)
    mask = torch.rand(3, 4, 5) > 0.5
    mask[1, 2] = False  # an empty row
    ref = attn(x, ctx, mask)
    gx, gc = torch.autograd.grad(ref.square().sum(), (x, ctx))
    prepared = prepare_mask(mask, 3)
    assert prepared.bias.shape == (3, 1, 4, 5) and prepared.empty is not None
    out = attn(x, ctx, prepared)
    torch.testing.assert_close(out, ref)
    assert torch.all(out[1, 2] == 0)
    hx, hc = torch.autograd.grad(out.square().sum(), (x, ctx))
    torch.testing.assert_close(hx, gx)
    torch.testing.assert_close(hc, gc)
    full = prepare_mask(torch.ones(1, 1, 5, dtype=torch.bool), 3)  # broadcast rows, none empty
    assert full.empty is None and full.bias.shape == (3, 1, 1, 5)
    torch.testing.assert_close(attn(x, ctx, full), attn(x, ctx))

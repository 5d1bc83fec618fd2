"""The one attention module (self and cross) and the pre-norm residual blocks built on it.

Masks are boolean, ``True`` where a query may attend to a key, broadcastable to ``(N, Q, K)``. A query row
with no allowed key (a fully padded row) attends to nothing: its output is exactly zero rather than NaN,
and it contributes no gradient. A mask shared by several attention calls can be turned once into a
:class:`PreparedMask` (:func:`prepare_mask`: the additive float bias that SDPA's CPU kernel runs fastest with,
and the empty rows found once), which every call then takes in place of the boolean mask, with the same result.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


def xavier_linears(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every ``nn.Linear`` in ``module`` (the models' base init)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


@dataclass(frozen=True)
class PreparedMask:
    """A boolean mask made ready for :class:`Attention` once, for every call that shares it.

    Attributes:
        bias: ``(N, 1, Q|1, K)`` float, 0 where a query may attend to a key and ``-inf`` where not (an empty
            row is all 0: it attends uniformly and its output is zeroed).
        empty: ``(N, Q|1, 1)`` bool, the rows with no allowed key; None when every row has one.
    """

    bias: torch.Tensor
    empty: torch.Tensor | None


def prepare_mask(mask: torch.Tensor, n: int, dtype: torch.dtype = torch.float32) -> PreparedMask:
    """:class:`PreparedMask` of a boolean ``mask (N|1, Q|1, K)`` for ``n`` sequences, the bias in ``dtype``."""
    mask = mask.expand(n, *mask.shape[1:])
    empty = ~mask.any(-1, keepdim=True)  # (N, Q|1, 1)
    if not torch.compiler.is_compiling() and not bool(empty.any()):  # (a compiled step keeps the zeroing: no sync)
        empty = None
    allowed = mask if empty is None else mask | empty
    bias = torch.zeros(allowed.shape, dtype=dtype, device=mask.device).masked_fill_(~allowed, float("-inf"))
    return PreparedMask(bias[:, None], empty)


#: Under ``torch.compile``, attention as explicit products and a softmax (which the compiler fuses with the scale
#: and the mask) instead of the SDPA kernel, whose fixed cost per call dominates at the training step's tiny
#: sequences (16-24 keys). The same maths; the eager path always uses SDPA.
COMPILED_MATH_ATTENTION = True


def _math_attention(q, k, v, bias, dropout_p: float):
    """``softmax(q kᵀ / sqrt(d) + bias) v`` for ``(N, H, Q|K, d)`` inputs and a float or boolean ``bias``."""
    scores = (q * q.shape[-1] ** -0.5) @ k.transpose(-1, -2)  # (N, H, Q, K)
    if bias is not None:
        scores = scores.masked_fill(~bias, float("-inf")) if bias.dtype == torch.bool else scores + bias
    w = scores.softmax(-1)
    if dropout_p > 0:
        w = F.dropout(w, dropout_p)
    return w @ v


class Attention(nn.Module):
    """Multi-head attention on ``F.scaled_dot_product_attention``; ``context=None`` means self-attention.

    Args:
        dim: query (and output) width.
        heads: number of heads (``dim`` must divide by it).
        context_dim: key/value input width (``dim`` when None).
        dropout: attention dropout during training.
    """

    def __init__(self, dim: int, heads: int, context_dim: int | None = None, dropout: float = 0.0):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.dropout = dropout
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_kv = nn.Linear(context_dim or dim, 2 * dim, bias=False)
        self.to_out = nn.Linear(dim, dim)

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None = None, mask: torch.Tensor | PreparedMask | None = None
    ):
        """Attend from ``x (N, Q, D)`` to ``context (N, K, Dc)`` (``x`` when None) under ``mask (N|1, Q|1, K)``
        (boolean, or the same made ready by :func:`prepare_mask`)."""
        ctx = x if context is None else context
        n, nq, dim = x.shape
        q = self.to_q(x).view(n, nq, self.heads, -1).transpose(1, 2)  # (N, H, Q, d)
        k, v = self.to_kv(ctx).view(n, ctx.shape[1], 2, self.heads, -1).transpose(1, 3).unbind(2)  # 2 x (N, H, K, d)
        empty = bias = None
        if isinstance(mask, torch.Tensor):
            mask = mask.expand(n, nq, ctx.shape[1])  # (N, Q, K)
            empty = ~mask.any(-1, keepdim=True)  # (N, Q, 1) rows with no key
            bias = (mask | empty)[:, None]  # (N, 1, Q, K): an empty row attends uniformly, zeroed below
        elif mask is not None:
            empty, bias = mask.empty, mask.bias.to(q.dtype)
        p = self.dropout if self.training else 0.0
        if torch.compiler.is_compiling() and COMPILED_MATH_ATTENTION:
            out = _math_attention(q, k, v, bias, p)  # (N, H, Q, d)
        else:
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, dropout_p=p)  # (N, H, Q, d)
        out = self.to_out(out.transpose(1, 2).reshape(n, nq, dim))  # (N, Q, D)
        if empty is not None:
            out = out.masked_fill(empty, 0.0)
        return out


class MLP(nn.Module):
    def __init__(self, dim: int, ratio: float = 2.0, dropout: float = 0.0):
        super().__init__()
        hidden = int(dim * ratio)
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class AttnBlock(nn.Module):
    """``x + Attn(LN(x), LN(context))``: pre-norm residual attention (self when no context is given)."""

    def __init__(self, dim: int, heads: int, context_dim: int | None = None, dropout: float = 0.0):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.norm_ctx = nn.LayerNorm(context_dim or dim) if context_dim is not None else None
        self.attn = Attention(dim, heads, context_dim, dropout)

    def forward(self, x, context=None, mask=None):
        ctx = None if context is None else (self.norm_ctx(context) if self.norm_ctx is not None else context)
        return x + self.attn(self.norm(x), ctx, mask)


class FFBlock(nn.Module):
    """``x + MLP(LN(x))``."""

    def __init__(self, dim: int, ratio: float = 2.0, dropout: float = 0.0):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = MLP(dim, ratio, dropout)

    def forward(self, x):
        return x + self.mlp(self.norm(x))

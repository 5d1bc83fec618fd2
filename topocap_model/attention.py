"""The one attention module (self and cross) and the pre-norm residual blocks built on it.

Masks are boolean, ``True`` where a query may attend to a key, broadcastable to ``(N, Q, K)``. A query row
with no allowed key (a fully padded row) attends to nothing: its output is exactly zero rather than NaN,
and it contributes no gradient.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn


def xavier_linears(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every ``nn.Linear`` in ``module`` (the models' base init)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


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

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None, mask: torch.Tensor | None = None):
        """Attend from ``x (N, Q, D)`` to ``context (N, K, Dc)`` (``x`` when None) under ``mask (N|1, Q|1, K)``."""
        ctx = x if context is None else context
        q = rearrange(self.to_q(x), "n q (h d) -> n h q d", h=self.heads)  # (N, H, Q, d)
        k, v = rearrange(self.to_kv(ctx), "n k (two h d) -> two n h k d", two=2, h=self.heads)  # 2 x (N, H, K, d)
        empty = None
        if mask is not None:
            mask = mask.expand(x.shape[0], x.shape[1], ctx.shape[1])  # (N, Q, K)
            empty = ~mask.any(-1, keepdim=True)  # (N, Q, 1) rows with no key
            mask = (mask | empty)[:, None]  # (N, 1, Q, K): an empty row attends uniformly, zeroed below
        p = self.dropout if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)  # (N, H, Q, d)
        out = self.to_out(rearrange(out, "n h q d -> n q (h d)"))  # (N, Q, D)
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

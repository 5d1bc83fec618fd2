"""Visual context: the context refinement transformer over per-frame patch tokens (the paper's C_vis -> C*).

Tokens of frames without visual evidence (missing, padded, or masked by sparse keyframe conditioning) are
replaced by learnable tokens, one per patch position; every token gets a sinusoidal code of its frame and
a learned code of its patch position. Layers alternate temporal attention (each patch position over the
frames: frame-to-frame coherence) and global attention (all tokens of the window: sequence-level context),
each followed by an MLP. Padded frames are never attended to.
"""

from __future__ import annotations

import torch
from einops import rearrange, repeat
from torch import nn

from ..attention import AttnBlock, FFBlock
from .embed import frame_positions, sinusoidal


class ContextRefiner(nn.Module):
    """``(B, T, P, C)`` visual tokens -> refined context ``(B, T*P, D)`` and its key mask ``(B, T*P)``.

    Args:
        in_dim: width C of the visual tokens.
        dim: model width D.
        tokens: P, patch tokens per frame.
        layers: number of (temporal, global) pairs.
        heads, mlp_ratio, dropout: as in the attention blocks.
    """

    def __init__(
        self, in_dim: int, dim: int, tokens: int, layers: int, heads: int, mlp_ratio: float = 4.0, dropout: float = 0.0
    ):
        super().__init__()
        self.dim = dim
        self.proj = nn.Sequential(nn.LayerNorm(in_dim), nn.Linear(in_dim, dim))
        self.missing = nn.Parameter(torch.randn(tokens, dim) * 0.02)  # learnable tokens of frames without evidence
        self.patch_pos = nn.Parameter(torch.randn(tokens, dim) * 0.02)
        self.temporal = nn.ModuleList(AttnBlock(dim, heads, dropout=dropout) for _ in range(layers))
        self.glob = nn.ModuleList(AttnBlock(dim, heads, dropout=dropout) for _ in range(layers))
        self.ff = nn.ModuleList(FFBlock(dim, mlp_ratio, dropout) for _ in range(2 * layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, tokens: torch.Tensor, visible: torch.Tensor, frame_mask: torch.Tensor):
        """Refine the context.

        Args:
            tokens: ``(B, T, P, C)`` visual tokens (any value where not ``visible``).
            visible: ``(B, T)`` bool, True where the frame's evidence is given.
            frame_mask: ``(B, T)`` bool, True for real (non-padded) frames.

        Returns:
            ``context (B, T*P, D)`` and ``mask (B, T*P)`` (False for padded frames).
        """
        b, t, p, _ = tokens.shape
        x = self.proj(tokens)  # (B, T, P, D)
        x = torch.where(visible[..., None, None], x, self.missing.to(x.dtype))  # (B, T, P, D)
        x = x + self.patch_pos + sinusoidal(frame_positions(t, x.device), self.dim).to(x.dtype)[None, :, None]
        tmask = repeat(frame_mask, "b s -> (b p) 1 s", p=p)  # (BP, 1, T)
        gmask = repeat(frame_mask, "b s -> b 1 (s p)", p=p)  # (B, 1, T*P)
        for i, (ta, ga) in enumerate(zip(self.temporal, self.glob, strict=True)):
            h = rearrange(x, "b t p d -> (b p) t d")  # (BP, T, D)
            h = self.ff[2 * i](ta(h, mask=tmask))  # (BP, T, D)
            h = rearrange(h, "(b p) t d -> b (t p) d", b=b)  # (B, T*P, D)
            h = self.ff[2 * i + 1](ga(h, mask=gmask))  # (B, T*P, D)
            x = rearrange(h, "b (t p) d -> b t p d", p=p)  # (B, T, P, D)
        ctx = self.norm(rearrange(x, "b t p d -> b (t p) d"))  # (B, T*P, D)
        return ctx, repeat(frame_mask, "b s -> b (s p)", p=p)

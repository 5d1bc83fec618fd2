"""The latent DiT: predicts the velocity of z ``(B, T, L, d)`` at flow time t.

Each of the ``T*L`` latent tokens gets a sinusoidal code of its frame and a learned code of its latent
slot. A block is adaLN-Zero self-attention over all tokens of the window (padded frames masked), plain
pre-norm cross-attention to the conditioning tokens (the refined visual context C* and the canonical
structure tokens C_skel), and an adaLN-Zero MLP; the flow-time embedding drives every modulation. The
modulations, their gates and the output layer start at zero, so an untrained model predicts zero velocity
and each block starts as the identity.
"""

from __future__ import annotations

import torch
from einops import rearrange, repeat
from torch import nn

from ..attention import MLP, Attention, AttnBlock, xavier_linears
from .embed import TimeEmbedding, frame_positions, modulate, sinusoidal


class DiTBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, heads, dropout=dropout)
        self.cross = AttnBlock(dim, heads, dim, dropout)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = MLP(dim, mlp_ratio, dropout)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))

    def forward(self, x, c, mask, context, context_mask):
        """``x (B, N, D)``, ``c (B, D)``, ``mask (B, 1, N)``, ``context (B, M, D)``, ``context_mask (B, 1, M)``."""
        shift_msa, scale_msa, gate_msa, shift_mlp, scale_mlp, gate_mlp = self.adaLN_modulation(c).chunk(6, dim=1)
        x = x + gate_msa[:, None] * self.attn(modulate(self.norm1(x), shift_msa, scale_msa), mask=mask)  # (B, N, D)
        x = self.cross(x, context, mask=context_mask)  # (B, N, D)
        return x + gate_mlp[:, None] * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))  # (B, N, D)


class FinalLayer(nn.Module):
    def __init__(self, dim: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(dim, out_dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))

    def forward(self, x, c):
        shift, scale = self.adaLN_modulation(c).chunk(2, dim=1)
        return self.linear(modulate(self.norm(x), shift, scale))  # (B, N, out)


class LatentDiT(nn.Module):
    """Velocity model of z; see the module docstring.

    Args:
        latent_dim: d of z.
        num_latents: L, latent slots per frame.
        dim, depth, heads, mlp_ratio, dropout: width, blocks and attention settings.
    """

    def __init__(
        self,
        latent_dim: int,
        num_latents: int,
        dim: int,
        depth: int,
        heads: int,
        mlp_ratio: float = 4.0,
        dropout: float = 0.0,
    ):
        super().__init__()
        self.dim = dim
        self.x_in = nn.Linear(latent_dim, dim)
        self.slot = nn.Parameter(torch.randn(num_latents, dim) * 0.02)
        self.t_embed = TimeEmbedding(dim)
        self.blocks = nn.ModuleList(DiTBlock(dim, heads, mlp_ratio, dropout) for _ in range(depth))
        self.final = FinalLayer(dim, latent_dim)
        self.initialize_weights()

    def initialize_weights(self):
        xavier_linears(self)
        nn.init.normal_(self.t_embed.mlp[0].weight, std=0.02)
        nn.init.normal_(self.t_embed.mlp[2].weight, std=0.02)
        for blk in self.blocks:  # adaLN-Zero: every block starts as the identity
            nn.init.zeros_(blk.adaLN_modulation[-1].weight)
            nn.init.zeros_(blk.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.adaLN_modulation[-1].weight)
        nn.init.zeros_(self.final.adaLN_modulation[-1].bias)
        nn.init.zeros_(self.final.linear.weight)
        nn.init.zeros_(self.final.linear.bias)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
        frame_mask: torch.Tensor,
    ) -> torch.Tensor:
        """Velocity of ``x``.

        Args:
            x: ``(B, T, L, d)`` the noisy latent.
            t: ``(B,)`` flow times in [0, 1].
            context: ``(B, M, D)`` conditioning tokens; ``context_mask (B, M)`` True where real.
            frame_mask: ``(B, T)`` True for real frames.

        Returns:
            ``(B, T, L, d)``; zero on padded frames.
        """
        b, t_len, n_lat, _ = x.shape
        h = self.x_in(x) + self.slot  # (B, T, L, D)
        h = h + sinusoidal(frame_positions(t_len, x.device), self.dim).to(h.dtype)[None, :, None]  # (B, T, L, D)
        h = rearrange(h, "b t l d -> b (t l) d")  # (B, N, D)
        c = self.t_embed(t)  # (B, D)
        mask = repeat(frame_mask, "b s -> b 1 (s l)", l=n_lat)  # (B, 1, N)
        cmask = context_mask[:, None]  # (B, 1, M)
        for blk in self.blocks:
            h = blk(h, c, mask, context, cmask)  # (B, N, D)
        v = rearrange(self.final(h, c), "b (t l) d -> b t l d", t=t_len)  # (B, T, L, d)
        return v * frame_mask[:, :, None, None].to(v.dtype)

"""Sinusoidal embeddings shared by the flow model's parts, and DiT's ``modulate``."""

from __future__ import annotations

import math

import torch
from torch import nn


def sinusoidal(x: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """``(..., dim)`` sine/cosine code of the (possibly fractional) positions ``x (...)``."""
    half = dim // 2
    freq = torch.exp(-math.log(max_period) * torch.arange(half, device=x.device, dtype=torch.float32) / half)
    ang = x.float()[..., None] * freq  # (..., half)
    code = torch.cat([torch.cos(ang), torch.sin(ang)], -1)  # (..., 2 half)
    if dim % 2:
        code = torch.cat([code, torch.zeros_like(code[..., :1])], -1)
    return code


def frame_positions(t: int, device) -> torch.Tensor:
    """``(t,)`` frame indices 0..t-1 as floats."""
    return torch.arange(t, device=device, dtype=torch.float32)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """adaLN: ``x (B, N, D) * (1 + scale (B, D)) + shift (B, D)``."""
    return x * (1 + scale[:, None]) + shift[:, None]


class TimeEmbedding(nn.Module):
    """Flow time ``t (B,)`` in [0, 1] -> ``(B, D)``: a sinusoidal code of ``1000 t`` and an MLP."""

    def __init__(self, dim: int, freq_dim: int = 128):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoidal(1000.0 * t, self.freq_dim).to(self.mlp[0].weight.dtype))  # (B, D)

"""The built-in visual encoder: a small convolutional patch encoder trained from scratch (the offline default)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import VisualEncoder


class BuiltinEncoder(VisualEncoder):
    """Four stride-2 conv stages (GroupNorm, GELU), then adaptive pooling to a ``grid x grid`` token map.

    Args:
        width: channels of the last stage (the token width); earlier stages use width/4, width/2, width.
        grid: tokens per side.
    """

    frozen = False

    def __init__(self, width: int = 64, grid: int = 4):
        super().__init__()
        self.out_dim, self.grid = width, grid
        chans = [3, max(8, width // 4), max(8, width // 2), width, width]
        layers: list[nn.Module] = []
        for cin, cout in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.GroupNorm(math.gcd(8, cout), cout), nn.GELU()]
        self.net = nn.Sequential(*layers)
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """``frames (N, 3, H, W)`` in [0, 1] -> ``(N, grid**2, width)``."""
        x = self.net(frames - self.mean)  # (N, C, H/16, W/16)
        x = nn.functional.adaptive_avg_pool2d(x, self.grid)  # (N, C, g, g)
        return x.flatten(2).transpose(1, 2)  # (N, P, C)

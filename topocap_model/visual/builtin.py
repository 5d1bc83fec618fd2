"""The built-in visual encoder: a small convolutional patch encoder trained from scratch (the offline default)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .base import VisualEncoder

#: The stage whose feature map the keypoints are read from (0-based; stride 2 ** (stage + 1) in pixels): the
#: second, at a quarter of the frame's resolution (16 x 16 for 64 px frames), fine enough to place the
#: character to about a pixel, and after two convolutions of context.
KEYPOINT_STAGE = 1


def pixel_centres(n: int, device=None, dtype=None) -> torch.Tensor:
    """``(n,)``: the centres of ``n`` pixels along one axis in normalised coordinates, -1 to 1 across the map."""
    return (torch.arange(n, device=device, dtype=dtype) + 0.5) * (2.0 / n) - 1.0


def spatial_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Soft keypoints of heat maps ``logits (N, K, h, w)``: ``(N, K, 4)``, per map the expected image position
    ``(x, y)`` under its softmax over the pixels and the spread ``(sx, sy)`` (standard deviation) about it, all in
    the frame's normalised coordinates (-1 to 1 across the image, +y down), so that the values do not depend on
    the map's resolution."""
    n, k, h, w = logits.shape
    prob = logits.flatten(2).float().softmax(-1).view(n, k, h, w)  # (N, K, h, w)
    ys, xs = pixel_centres(h, logits.device, prob.dtype), pixel_centres(w, logits.device, prob.dtype)
    px, py = prob.sum(2), prob.sum(3)  # marginals (N, K, w), (N, K, h)
    mx, my = (px * xs).sum(-1), (py * ys).sum(-1)  # (N, K)
    sx = ((px * xs**2).sum(-1) - mx**2).clamp_min(0.0).add(1e-6).sqrt()
    sy = ((py * ys**2).sum(-1) - my**2).clamp_min(0.0).add(1e-6).sqrt()
    return torch.stack([mx, my, sx, sy], -1)


def _residual_block(channels: int) -> nn.Sequential:
    """A 3x3 convolution at the stage's resolution, GroupNorm, GELU (the stage adds it to its features)."""
    return nn.Sequential(
        nn.Conv2d(channels, channels, 3, padding=1), nn.GroupNorm(math.gcd(8, channels), channels), nn.GELU()
    )


class BuiltinEncoder(VisualEncoder):
    """Four stride-2 conv stages (GroupNorm, GELU), then adaptive pooling to a ``grid x grid`` token map.

    With ``keypoints`` K > 0, one more token per frame says *where* the character is: K heat maps (a 1x1
    convolution of the second stage's features, :data:`KEYPOINT_STAGE`) are turned into soft keypoints by a
    spatial softmax (:func:`spatial_softmax`: expected position and spread of each map), and a linear layer
    maps their ``4K`` numbers to a token. Pooling to a few patch tokens keeps what is in each cell but
    blurs where in the cell it is; a creature's travel across the frame (most of a motion's error when it
    is missed: benchmarks/results/topocap-log.md) is such a shift of position and, towards or away from the
    camera, of spread. The token count is then ``grid**2 + 1`` (:attr:`tokens`).

    With ``depth`` D > 1, each stage's stride-2 convolution is followed by D - 1 residual blocks (a 3x3
    convolution, GroupNorm, GELU, added to the stage's features): more layers to read a pose with, at the same
    resolution. D = 1 is the four-layer encoder with the parameter names it always had.

    Args:
        width: channels of the last stage (the token width); earlier stages use width/4, width/2, width.
        grid: tokens per side.
        keypoints: K soft keypoints read into one extra token per frame (0: none, the patch tokens only).
        depth: convolutions per stage (1: the stride-2 one only).
    """

    frozen = False

    def __init__(self, width: int = 64, grid: int = 4, keypoints: int = 0, depth: int = 1):
        super().__init__()
        if keypoints < 0:
            raise ValueError(f"keypoints must be >= 0, got {keypoints}")
        if depth < 1:
            raise ValueError(f"depth (convolutions per stage) must be >= 1, got {depth}")
        self.out_dim, self.grid, self.keypoints, self.depth = width, grid, keypoints, depth
        self.extra_tokens = 1 if keypoints else 0
        chans = [3, max(8, width // 4), max(8, width // 2), width, width]
        self.channels = chans[1:]  # of the four stages' maps (:meth:`stages`)
        layers: list[nn.Module] = []
        for cin, cout in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.GroupNorm(math.gcd(8, cout), cout), nn.GELU()]
        self.net = nn.Sequential(*layers)
        self.blocks = None
        if depth > 1:
            self.blocks = nn.ModuleList(nn.ModuleList(_residual_block(c) for _ in range(depth - 1)) for c in chans[1:])
        self.heat = self.kp_token = None
        if keypoints:
            self.heat = nn.Conv2d(chans[KEYPOINT_STAGE + 1], keypoints, 1)
            self.kp_token = nn.Linear(4 * keypoints, width)
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)

    def stages(self, frames: torch.Tensor) -> list[torch.Tensor]:
        """``frames (N, 3, H, W)`` in [0, 1] -> the four stages' feature maps, at strides 2, 4, 8 and 16 (channels
        :attr:`channels`: width/4, width/2, width, width, at least 8)."""
        x = frames - self.mean
        maps = []
        for stage in range(4):
            x = self.net[3 * stage + 2](self.net[3 * stage + 1](self.net[3 * stage](x)))
            if self.blocks is not None:
                for block in self.blocks[stage]:
                    x = x + block(x)
            maps.append(x)
        return maps

    def patch_tokens(self, last: torch.Tensor) -> torch.Tensor:
        """The last stage's map ``(N, C, h, w)`` pooled to ``(N, grid**2, C)`` patch tokens."""
        x = nn.functional.adaptive_avg_pool2d(last, self.grid)  # (N, C, g, g)
        return x.flatten(2).transpose(1, 2)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """``frames (N, 3, H, W)`` in [0, 1] -> ``(N, tokens, width)``: the ``grid**2`` patch tokens, then the
        keypoint token when there is one."""
        maps = self.stages(frames)
        tokens = self.patch_tokens(maps[-1])  # (N, P, C)
        if self.heat is None:
            return tokens
        kp = spatial_softmax(self.heat(maps[KEYPOINT_STAGE]))  # (N, K, 4)
        kp_tok = self.kp_token(kp.flatten(1).to(tokens.dtype))[:, None]  # (N, 1, C)
        return torch.cat([tokens, kp_tok], 1)  # (N, P + 1, C)

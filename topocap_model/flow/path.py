"""The rectified-flow (conditional optimal-transport) probability path.

With noise ``x0 ~ N(0, I)`` at ``t = 0`` and data ``x1`` at ``t = 1``, the path is the straight line
``x_t = (1 - t) x0 + t x1`` and its velocity ``dx_t/dt = x1 - x0`` is the regression target of the velocity
model. Times are drawn from a logit-normal (``sigmoid(N(m, s))``), which puts more training on the middle of
the path, where the velocity is hardest to predict; ``s = 0`` falls back to uniform times.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class PathSample:
    x_t: torch.Tensor  # (B, ...) the point on the path at time t
    velocity: torch.Tensor  # (B, ...) the target velocity x1 - x0
    t: torch.Tensor  # (B,) times in [0, 1]


class RectifiedFlowPath:
    """Straight-line path between noise and data; see the module docstring."""

    def __init__(self, logit_mean: float = 0.0, logit_std: float = 1.0):
        self.logit_mean = logit_mean
        self.logit_std = logit_std

    def sample_t(self, n: int, device, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n,)`` training times in (0, 1)."""
        if self.logit_std <= 0:
            return torch.rand(n, device=device, generator=generator)
        u = torch.randn(n, device=device, generator=generator) * self.logit_std + self.logit_mean
        return torch.sigmoid(u)

    def sample(self, x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> PathSample:
        """The path at times ``t (B,)`` between ``x0`` and ``x1`` (both ``(B, ...)``)."""
        if x0.shape != x1.shape or t.shape != x0.shape[:1]:
            raise ValueError(f"shapes x0 {tuple(x0.shape)}, x1 {tuple(x1.shape)}, t {tuple(t.shape)} do not agree")
        tt = t.view(-1, *([1] * (x1.ndim - 1))).to(x1.dtype)  # (B, 1, ...)
        return PathSample(x_t=(1 - tt) * x0 + tt * x1, velocity=x1 - x0, t=t)

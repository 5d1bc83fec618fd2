"""ODE samplers of a velocity model from noise (t = 0) to data (t = 1): Euler and Heun, with a step count.

The velocity model is called as ``velocity(x, t, **cond)`` with ``t (B,)``; ``cond`` is passed through
untouched. :func:`initial_noise` draws the starting point from a seeded generator, so a sample is
deterministic for a seed (and independent of the global RNG state).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

METHODS = ("euler", "heun")


def initial_noise(shape: tuple[int, ...], seed: int, device="cpu", dtype=torch.float32) -> torch.Tensor:
    """Standard normal noise of ``shape`` from a CPU generator seeded with ``seed`` (same values on any device)."""
    g = torch.Generator().manual_seed(int(seed))
    return torch.randn(shape, generator=g, dtype=torch.float32).to(device=device, dtype=dtype)


@torch.no_grad()
def solve(
    velocity: Callable[..., torch.Tensor], x0: torch.Tensor, steps: int = 16, method: str = "heun", **cond
) -> torch.Tensor:
    """Integrate ``dx/dt = velocity(x, t, **cond)`` from ``x0`` at t = 0 to t = 1 on ``steps`` uniform steps.

    Args:
        velocity: the model, ``(x (B, ...), t (B,), **cond) -> (B, ...)``.
        x0: the starting noise ``(B, ...)``.
        steps: number of steps (Heun evaluates the model twice per step).
        method: ``euler`` (first order) or ``heun`` (second order, trapezoidal corrector).
    """
    if method not in METHODS:
        raise ValueError(f"unknown sampler {method!r}; choose from {METHODS}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    b = x0.shape[0]
    ts = torch.linspace(0.0, 1.0, steps + 1, device=x0.device)
    x = x0
    for i in range(steps):
        t0, t1 = ts[i], ts[i + 1]
        h = t1 - t0
        v0 = velocity(x, t0.expand(b), **cond)  # (B, ...)
        if method == "euler":
            x = x + h * v0
            continue
        x_pred = x + h * v0
        v1 = velocity(x_pred, t1.expand(b), **cond)  # (B, ...)
        x = x + 0.5 * h * (v0 + v1)
    return x

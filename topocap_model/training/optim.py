"""AdamW with decoupled weight decay on matrices only, the warm-up + cosine learning-rate schedule, and how far
through its budget a run is (:func:`budget_fraction`, what a model's training schedule reads)."""

from __future__ import annotations

import math

import torch

from ..config import TrainConfig


def build_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters; biases, norms and other vectors get no weight decay."""
    decay, no_decay = [], []
    for n, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.ndim < 2 or "norm" in n else decay).append(p)
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    # fused: one kernel for all parameters, not a loop of small ops
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=(0.9, 0.99), fused=True)


def budget_fraction(step: int, cfg: TrainConfig, elapsed_s: float = 0.0) -> float:
    """How much of the training budget is used, in [0, 1]: the larger of the step fraction (``step / steps``) and,
    under a time budget (``max_minutes``), the fraction of the time used, so that it reaches 1 whichever runs out
    first."""
    done = step / max(1, cfg.steps)
    if cfg.max_minutes:
        done = max(done, elapsed_s / (60.0 * cfg.max_minutes))
    return min(1.0, max(0.0, done))


def lr_at(step: int, cfg: TrainConfig, elapsed_s: float = 0.0) -> float:
    """Warm-up then cosine, as a multiple of ``cfg.lr``.

    The cosine's progress is the larger of the step fraction and, under a time budget (``max_minutes``),
    the fraction of the budget used, so a budgeted run still anneals to ``min_lr_ratio``.
    """
    if step < cfg.warmup:
        return (step + 1) / max(1, cfg.warmup)
    prog = (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup)
    if cfg.max_minutes:
        prog = max(prog, elapsed_s / (60.0 * cfg.max_minutes))
    prog = min(1.0, prog)
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * prog))

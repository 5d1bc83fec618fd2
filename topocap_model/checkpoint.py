"""Checkpoints: the configs as plain dicts plus tensors, written atomically, read with ``weights_only=True``.

A checkpoint is a ``torch.save`` of a dict holding ``model_config`` and ``train_config`` (``asdict`` of the
dataclasses), ``model`` and ``ema`` state dicts, the optimizer state, the step and the
elapsed training time. Nothing in it is pickled code, so ``torch.load(..., weights_only=True)`` reads it and
the model is rebuilt from the stored config.
"""

from __future__ import annotations

import copy
import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch

from .cvae import CVAEConfig, GraphCVAE


def save(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write ``state`` to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load(path: str | os.PathLike, map_location="cpu") -> dict[str, Any]:
    """Read a checkpoint (``weights_only=True``); ValueError naming the file when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises several types for a bad file
        raise ValueError(f"{path}: not a readable checkpoint ({e})") from e
    if not isinstance(state, dict) or "model_config" not in state or "model" not in state:
        raise ValueError(f"{path}: not a TopoCap checkpoint (no model_config/model)")
    return state


def config_from_dict(d: dict[str, Any]) -> CVAEConfig:
    """Rebuild a :class:`CVAEConfig`, ignoring keys a newer version may have added."""
    names = {f.name for f in fields(CVAEConfig)}
    return CVAEConfig(**{k: v for k, v in d.items() if k in names})


def load_model(path: str | os.PathLike, use_ema: bool = True, map_location="cpu") -> tuple[GraphCVAE, dict]:
    """The model of a checkpoint (its EMA weights when present and ``use_ema``), in eval mode."""
    state = load(path, map_location)
    model = GraphCVAE(config_from_dict(state["model_config"]))
    weights = state.get("ema") if use_ema and state.get("ema") else state["model"]
    model.load_state_dict(weights)
    return model.eval(), state


class EMA:
    """Exponential moving average of a model's parameters and buffers."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        pairs = self._pairs(model)
        if pairs[0]:
            torch._foreach_lerp_(pairs[0], pairs[1], 1.0 - self.decay)  # one call for all floating tensors
        for e, p in zip(pairs[2], pairs[3], strict=True):
            e.copy_(p)

    def _pairs(self, model: torch.nn.Module):
        """(EMA floats, model floats, EMA others, model others), cached while ``model``'s parameters stay put."""
        key = (id(model), tuple(p.data_ptr() for p in model.parameters()))
        if getattr(self, "_key", None) != key:
            ema, cur = list(self.model.state_dict().values()), list(model.state_dict().values())
            fl = [i for i, e in enumerate(ema) if e.dtype.is_floating_point]
            rest = [i for i, e in enumerate(ema) if not e.dtype.is_floating_point]
            self._cache = ([ema[i] for i in fl], [cur[i].detach() for i in fl], [ema[i] for i in rest],
                           [cur[i] for i in rest])  # fmt: skip
            self._key = key
        return self._cache


def model_config_dict(cfg: CVAEConfig) -> dict[str, Any]:
    return asdict(cfg)

"""Checkpoints: resumable training state (``.pt``) and published weights (``model.safetensors`` + ``config.json``).

A run folder holds

* ``last.pt`` (and ``final.pt`` at the end): the resumable training state, a ``torch.save`` of a dict with
  ``model_name`` (the registry name), ``model_config`` and ``train_config`` (``asdict`` of the dataclasses),
  ``model`` and ``ema`` state dicts, the optimizer state, the step and the elapsed time. Nothing in it is
  pickled code, so ``torch.load(..., weights_only=True)`` reads it;
* ``model.safetensors`` and ``config.json`` beside it: the weights to use (the EMA when there is one) and
  ``{"model_name", "model_config", "train_config", "step", "weights"}``. This pair is what ``eval``,
  ``retarget`` and ``animate`` read; it holds no optimizer state.

:func:`load_model` takes either form (a run folder, its ``model.safetensors``, or a ``.pt``) and rebuilds the
model from the stored name and config. Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def _atomic(path: Path, write) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)
    return path


def save(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Write a training state to ``path`` via a temporary file and an atomic rename."""
    return _atomic(Path(path), lambda tmp: torch.save(state, tmp))


def load(path: str | os.PathLike, map_location="cpu") -> dict[str, Any]:
    """Read a training state (``weights_only=True``); ValueError naming the file when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises several types for a bad file
        raise ValueError(f"{path}: not a readable checkpoint ({e})") from e
    if not isinstance(state, dict) or "model_config" not in state or "model" not in state:
        raise ValueError(f"{path}: not a TopoCap checkpoint (no model_config/model)")
    state.setdefault("model_name", "cvae")  # states written before the registry held only the CVAE
    return state


def export(
    folder: str | os.PathLike,
    model_name: str,
    model_config: Any,
    train_config: Any,
    weights: dict[str, torch.Tensor],
    step: int,
    which: str = "ema",
) -> Path:
    """Write ``folder/model.safetensors`` and ``folder/config.json``; returns the weights path."""
    from safetensors.torch import save_file

    folder = Path(folder)
    # safetensors refuses shared storage and non-contiguous tensors: store independent copies.
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in weights.items()}
    meta = {
        "model_name": model_name,
        "step": int(step),
        "weights": which,
        "model_config": model_config if isinstance(model_config, dict) else asdict(model_config),
        "train_config": train_config if isinstance(train_config, dict) else asdict(train_config),
    }
    w = _atomic(folder / WEIGHTS, lambda tmp: save_file(tensors, str(tmp), metadata={"model_name": model_name}))
    _atomic(folder / CONFIG, lambda tmp: tmp.write_text(json.dumps(meta, indent=2, sort_keys=True)))
    return w


def read(path: str | os.PathLike, use_ema: bool = True, map_location="cpu") -> tuple[dict, dict[str, torch.Tensor]]:
    """``(meta, weights)`` of a run folder, a ``model.safetensors`` file or a ``.pt`` training state.

    ``meta`` has ``model_name``, ``model_config`` and ``train_config`` (and ``step``).
    """
    path = Path(path)
    if path.is_dir():
        path = path / WEIGHTS
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        cfg_path = path.with_name(CONFIG)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such weights file")
        if not cfg_path.is_file():
            raise FileNotFoundError(f"{cfg_path}: missing beside {path.name} (it names the model and its config)")
        try:
            meta = json.loads(cfg_path.read_text())
            weights = load_file(str(path), device=str(map_location))
        except Exception as e:  # noqa: BLE001 - json and safetensors raise several types
            raise ValueError(f"{path}: not readable weights ({e})") from e
        if not isinstance(meta, dict) or "model_name" not in meta or "model_config" not in meta:
            raise ValueError(f"{cfg_path}: not a TopoCap config (no model_name/model_config)")
        return meta, weights
    state = load(path, map_location)
    weights = state.get("ema") if use_ema and state.get("ema") else state["model"]
    return state, weights


#: the most a stored config may ask for (parameters and buffers, float32); a checkpoint is untrusted input
MAX_MODEL_BYTES = 4 << 30


def check_model_size(spec, cfg, path) -> int:
    """Refuse a config whose model would exceed :data:`MAX_MODEL_BYTES`, counted on the ``meta`` device (shapes
    only, nothing allocated) before the real model is built; returns the count of values."""
    try:
        with torch.device("meta"):
            probe = spec.build(cfg)
    except Exception as e:  # noqa: BLE001 - a config its model cannot be built from is refused alike ...
        if "meta" not in str(e):
            why = f"{type(e).__name__}: {e}"
            raise ValueError(f"{path}: the stored {spec.name} config does not build a model ({why})") from e
        _check_config_ints(cfg, path, spec.name)  # ... but a backbone loaded from a folder cannot go on meta
        return 0
    n = sum(t.numel() for t in probe.parameters()) + sum(t.numel() for t in probe.buffers())
    if 4 * n > MAX_MODEL_BYTES:
        raise ValueError(
            f"{path}: the stored {spec.name} config asks for {n:,} values ({4 * n / 2**30:.1f} GiB), "
            f"above the {MAX_MODEL_BYTES / 2**30:g} GiB a checkpoint may ask for"
        )
    return n


#: the largest integer a stored config may hold where its model cannot be sized on the meta device
MAX_CONFIG_INT = 1 << 14


def _check_config_ints(cfg, path, name: str) -> None:
    """Refuse a config holding an integer field (a width, a count) no CPU model of this project would use."""
    from dataclasses import fields, is_dataclass

    for f in fields(cfg) if is_dataclass(cfg) else []:
        v = getattr(cfg, f.name)
        if is_dataclass(v):
            _check_config_ints(v, path, name)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_CONFIG_INT:
            raise ValueError(f"{path}: the stored {name} config asks for {f.name} = {v}, above {MAX_CONFIG_INT}")


def load_model(path: str | os.PathLike, use_ema: bool = True, map_location="cpu") -> tuple[torch.nn.Module, dict]:
    """The model stored at ``path`` (see :func:`read`), rebuilt from its registry name and config, in eval mode."""
    from . import registry
    from .config import config_from_dict

    meta, weights = read(path, use_ema, map_location)
    spec = registry.get(meta["model_name"])
    cfg = config_from_dict(spec.config_cls, meta["model_config"])
    check_model_size(spec, cfg, path)
    model = spec.build(cfg)
    try:
        model.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not match the stored {meta['model_name']} config ({e})") from e
    return model.eval(), meta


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
            self._cache = (
                [ema[i] for i in fl],
                [cur[i].detach() for i in fl],
                [ema[i] for i in rest],
                [cur[i] for i in rest],
            )
            self._key = key
        return self._cache

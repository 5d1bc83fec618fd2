"""Run configs: the shared :class:`TrainConfig`, YAML files with ``model:`` and ``train:`` sections, and
``key=value`` overrides from the command line.

A config file names a size preset of the model (``model.preset``) plus overrides of that model's config
dataclass, and overrides of :class:`TrainConfig` under ``train:``. Overrides on the command line are
``section.key=value`` (``model.dim=64``, ``train.steps=500``) or a bare ``key=value`` when only one of the
two sections has that key; values are parsed as YAML scalars (``true``, ``1e-3``, ``null``, ``[1, 2]``).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any


@dataclass
class TrainConfig:
    steps: int = 2000
    batch_size: int = 16
    window: int = 32  # frames per training item
    lr: float = 3e-4
    min_lr_ratio: float = 0.05  # cosine decays to lr * min_lr_ratio
    warmup: int = 100  # linear warm-up steps
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema: float = 0.995  # EMA decay per step (0 disables)
    amp: str = "bf16"  # bf16, fp16 or none; used only on CUDA
    balanced: bool = True  # sample every topology equally
    num_workers: int = 0
    log_every: int = 10
    ckpt_every: int = 200
    max_minutes: float | None = None  # stop (and checkpoint) after this much training time
    clock: str = "wall"  # what max_minutes counts: "wall" (elapsed time) or "cpu" (this process's CPU time)
    seed: int = 0
    # what only one model's training uses (compilation, augmentation, frame caches) is in that model's config
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes carried into the checkpoint


def _yaml():
    try:
        import yaml
    except ImportError as e:  # pragma: no cover - pyyaml ships with the torch extra
        raise ImportError("reading configs needs pyyaml: pip install 'mobjaverse[torch]'") from e
    return yaml


def build_dataclass(cls, d: dict[str, Any], where: str):
    """``cls(**d)``, or a ValueError naming ``where`` and the unknown keys."""
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected some of {sorted(names)}")
    return cls(**d)


def parse_overrides(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """``["model.dim=64", "steps=10"]`` -> ``{"model": {"dim": 64}, "": {"steps": 10}}`` (values as YAML)."""
    yaml = _yaml()
    out: dict[str, dict[str, Any]] = {"model": {}, "train": {}, "": {}}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r}: expected key=value (e.g. train.steps=100)")
        section, dot, name = key.rpartition(".")
        if dot and section not in ("model", "train"):
            raise ValueError(f"override {item!r}: section must be 'model' or 'train', not {section!r}")
        out[section if dot else ""][name] = _scalar(yaml.safe_load(value)) if value.strip() else None
    return out


def _scalar(v: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` as a string; numbers written that way are meant as floats."""
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v


def load_config(
    path: str | os.PathLike | None,
    presets: dict,
    config_cls,
    overrides: list[str] | None = None,
    default_preset: str = "smoke",
) -> tuple[Any, TrainConfig]:
    """A model config and a :class:`TrainConfig` from a YAML file (None: the defaults) and overrides.

    Args:
        path: YAML file with ``model:`` (``preset:`` plus overrides of ``config_cls``) and ``train:``.
        presets: the model's size presets, name -> factory returning a ``config_cls``.
        config_cls: the model's config dataclass.
        overrides: ``key=value`` strings (see :func:`parse_overrides`), applied after the file.
        default_preset: preset used when the file names none.
    """
    yaml = _yaml()
    doc: dict[str, Any] = {}
    where = "config"
    if path is not None:
        path = Path(path)
        where = str(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such config")
        doc = yaml.safe_load(path.read_text()) or {}
        if not isinstance(doc, dict):
            raise ValueError(f"{path}: a config is a mapping with model: and train: sections")
    model = dict(doc.get("model") or {})
    train = dict(doc.get("train") or {})
    ov = parse_overrides(overrides)
    model.update(ov["model"])
    train.update(ov["train"])
    model_names = {f.name for f in fields(config_cls)} | {"preset"}
    train_names = {f.name for f in fields(TrainConfig)}
    for k, v in ov[""].items():
        in_m, in_t = k in model_names, k in train_names
        if in_m and in_t:
            raise ValueError(f"override {k}={v!r} is ambiguous: write model.{k}= or train.{k}=")
        if not (in_m or in_t):
            raise ValueError(f"override {k!r}: neither a model nor a train key")
        (model if in_m else train)[k] = v
    preset = model.pop("preset", default_preset)
    if preset not in presets:
        raise ValueError(f"{where}: unknown model preset {preset!r}; choose from {sorted(presets)}")
    base = asdict(presets[preset]())
    unknown = sorted(set(model) - set(base))
    if unknown:
        raise ValueError(f"{where}: unknown model keys {unknown}")
    mcfg = config_cls(**{**base, **model})
    tcfg = build_dataclass(TrainConfig, train, f"{where} train")
    return mcfg, tcfg


def config_from_dict(cls, d: dict[str, Any]):
    """Rebuild a config dataclass from a stored dict, ignoring keys a newer version may have added."""
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in d.items() if k in names})
